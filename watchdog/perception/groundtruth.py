"""Stored perception ground truth: what a tracker comparison needs, kept in the dataset itself.

``watchdog generate --video`` records, for every episode, the simulator's segmentation-mask
truth next to the episode's arrays, so ``watchdog track --data D --compare`` reads only the
dataset (video + this group) and never replays the simulator (a replay cannot rebuild every
benign variation, e.g. a distractor that edits the model).

Layout, inside a native split file (:mod:`watchdog.io.dataset`), one optional group per episode::

    /episodes/<NNNNNN>/ground_truth/      attrs: schema="robot-watchdog/ground-truth",
                                                 version=1, source, image_size (H, W),
                                                 min_pixels (-1 = unknown)
        boxes0     (C, 4)    float64  frame-0 mask boxes (x1, y1, x2 + 1, y2 + 1) in pixels,
                                      NaN rows for entities not visible at frame 0
        centroids  (T, C, 2) float64  per-step mask centroids (x = column, y = row),
                                      NaN where the mask is empty
        valid      (T, C)    bool     the mask has >= min_pixels pixels
        pixels     (T, C)    int64    mask pixel counts (optional)

The episode readers ignore the group, so files with it stay ordinary split files. To add it to a
dataset you converted yourself, call :func:`write_ground_truth` on each split file.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.errors import DatasetError
from watchdog.perception.tracks import entity_masks, mask_centroids

GROUP = "ground_truth"
SCHEMA = "robot-watchdog/ground-truth"
VERSION = 1

__all__ = [
    "GROUP",
    "GroundTruth",
    "MaskRecorder",
    "read_ground_truth",
    "write_ground_truth",
]


@dataclasses.dataclass(frozen=True, eq=False)
class GroundTruth:
    """Segmentation-mask ground truth of one episode.

    Shapes::

        boxes0     (C, 4)     float64, NaN rows where absent at frame 0
        centroids  (T, C, 2)  float64, NaN where the mask is empty
        valid      (T, C)     bool
        pixels     (T, C)     int64 or None

    Attributes:
        boxes0: Frame-0 boxes (x1, y1, x2, y2), the tracker's initialisation.
        centroids: Per-step mask centroids.
        valid: Per-step validity (mask of at least ``min_pixels`` pixels).
        image_size: (H, W) of the frames.
        pixels: Per-step mask pixel counts, if known.
        min_pixels: Smallest valid mask (-1: unknown).
        source: Where the truth comes from (``sim-segmentation`` for generated datasets).
    """

    boxes0: np.ndarray
    centroids: np.ndarray
    valid: np.ndarray
    image_size: tuple[int, int]
    pixels: np.ndarray | None = None
    min_pixels: int = -1
    source: str = "sim-segmentation"

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "boxes0", np.asarray(self.boxes0, dtype=np.float64))
        set_(self, "centroids", np.asarray(self.centroids, dtype=np.float64))
        set_(self, "valid", np.asarray(self.valid, dtype=bool))
        set_(self, "image_size", tuple(int(v) for v in self.image_size))
        if self.pixels is not None:
            set_(self, "pixels", np.asarray(self.pixels, dtype=np.int64))
        T, C = self.valid.shape if self.valid.ndim == 2 else (-1, -1)
        problems = []
        if self.valid.ndim != 2:
            problems.append(f"valid must be (T, C), got {self.valid.shape}")
        elif self.centroids.shape != (T, C, 2):
            problems.append(f"centroids must be ({T}, {C}, 2), got {self.centroids.shape}")
        elif self.boxes0.shape != (C, 4):
            problems.append(f"boxes0 must be ({C}, 4), got {self.boxes0.shape}")
        elif self.pixels is not None and self.pixels.shape != (T, C):
            problems.append(f"pixels must be ({T}, {C}), got {self.pixels.shape}")
        elif not np.isfinite(self.centroids[self.valid]).all():
            problems.append("a valid step has a non-finite centroid")
        if problems:
            raise DatasetError(f"ground truth: {problems[0]}")

    @property
    def T(self) -> int:
        return int(self.valid.shape[0])

    @property
    def C(self) -> int:
        return int(self.valid.shape[1])

    @property
    def present0(self) -> np.ndarray:
        """(C,) bool: entities with a frame-0 box."""
        return np.asarray(np.isfinite(self.boxes0).all(1))

    @property
    def positions(self) -> np.ndarray:
        """(T, C, 2) centroids with 0 where invalid (for code that wants finite arrays)."""
        return np.where(self.valid[..., None], np.nan_to_num(self.centroids), 0.0)


class MaskRecorder:
    """``on_frame`` callback of :func:`sim_tasks.rollout` that records the mask ground truth.

    Per frame it reduces the entity image to per-entity pixel counts and centroids (three
    ``bincount`` calls, the same pixel-index convention as the renderer's, so a valid centroid
    equals the episode's mask position); at frame 0 it also takes each mask's bounding box, the
    oracle initialisation (:class:`~watchdog.perception.initialisers.base.OracleInitialiser`).

    Args:
        n_entities: C, entities with an index in the entity image (-1 = none).
        min_pixels: Smallest valid mask (the rollout's ``min_mask_pixels``).
    """

    def __init__(self, n_entities: int, min_pixels: int = 4) -> None:
        self.n_entities = int(n_entities)
        self.min_pixels = int(min_pixels)
        self._counts: list[np.ndarray] = []
        self._centroids: list[np.ndarray] = []
        self._boxes0: np.ndarray | None = None
        self._size: tuple[int, int] | None = None

    def __call__(self, frame: int, rgb: np.ndarray, entity_image: np.ndarray) -> None:
        if frame != len(self._counts):
            raise DatasetError(f"mask recorder: frame {frame} out of order")
        ent = np.asarray(entity_image)
        H, W = ent.shape
        C = self.n_entities
        ids = ent.ravel().astype(np.int64) + 1  # 0 = no entity
        cnt = np.bincount(ids, minlength=C + 1)[1 : C + 1]
        cols = np.tile(np.arange(W, dtype=np.float64), H)
        rows = np.repeat(np.arange(H, dtype=np.float64), W)
        sx = np.bincount(ids, weights=cols, minlength=C + 1)[1 : C + 1]
        sy = np.bincount(ids, weights=rows, minlength=C + 1)[1 : C + 1]
        with np.errstate(invalid="ignore", divide="ignore"):
            self._centroids.append(np.stack([sx / cnt, sy / cnt], axis=-1))
        self._counts.append(cnt.astype(np.int64))
        if frame == 0:
            self._size = (H, W)
            _, _, self._boxes0 = mask_centroids(entity_masks(ent, C), self.min_pixels)

    def result(self) -> GroundTruth:
        """The recorded :class:`GroundTruth` (at least one frame must have been recorded)."""
        if self._boxes0 is None or self._size is None:
            raise DatasetError("mask recorder: no frame recorded")
        pixels = np.stack(self._counts)  # (T, C)
        return GroundTruth(
            boxes0=self._boxes0,
            centroids=np.stack(self._centroids),
            valid=pixels >= self.min_pixels,
            image_size=self._size,
            pixels=pixels,
            min_pixels=self.min_pixels,
        )


# ----------------------------------------------------------------------------- HDF5
def _write_group(g: Any, gt: GroundTruth) -> None:
    g.attrs["schema"] = SCHEMA
    g.attrs["version"] = VERSION
    g.attrs["source"] = gt.source
    g.attrs["image_size"] = np.asarray(gt.image_size, dtype=np.int64)
    g.attrs["min_pixels"] = int(gt.min_pixels)
    arrays = {"boxes0": gt.boxes0, "centroids": gt.centroids, "valid": gt.valid}
    if gt.pixels is not None:
        arrays["pixels"] = gt.pixels
    for name, arr in arrays.items():
        g.create_dataset(name, data=arr, compression="gzip", compression_opts=4, shuffle=True)


def _read_group(g: Any, where: str) -> GroundTruth:
    a = g.attrs
    if a.get("schema") != SCHEMA or int(a.get("version", -1)) != VERSION:
        raise DatasetError(
            f"{where}: ground truth schema {a.get('schema')!r} version {a.get('version')} "
            f"is not supported (expected {SCHEMA!r} version {VERSION}); regenerate the dataset"
        )
    for name in ("boxes0", "centroids", "valid"):
        if name not in g:
            raise DatasetError(f"{where}: ground truth lacks {name!r}; regenerate the dataset")
    try:
        return GroundTruth(
            boxes0=g["boxes0"][()],
            centroids=g["centroids"][()],
            valid=g["valid"][()],
            image_size=tuple(int(v) for v in a["image_size"]),  # type: ignore[arg-type]
            pixels=g["pixels"][()] if "pixels" in g else None,
            min_pixels=int(a.get("min_pixels", -1)),
            source=str(a.get("source", "")),
        )
    except DatasetError as exc:
        raise DatasetError(f"{where}: {exc}") from None


def write_ground_truth(path: str | os.PathLike[str], truths: Sequence[GroundTruth | None]) -> None:
    """Add (or replace) the ground-truth groups of a native split file, in episode order.

    Writes in place; to keep a final file atomic, call it on the file under its temporary
    name before the rename (as :mod:`failure_injectors.generate` does).

    Args:
        path: A split file written by :func:`watchdog.io.dataset.write_split`.
        truths: One entry per episode of the file (None: leave that episode without one).

    Raises:
        DatasetError: the file is not a split file, the counts differ, or a truth does not
            match its episode's (T, C).
    """
    import h5py

    p = Path(path)
    try:
        f = h5py.File(p, "r+")
    except OSError as exc:
        raise DatasetError(f"{p}: cannot open the split file for writing ({exc})") from None
    with f:
        if "episodes" not in f:
            raise DatasetError(f"{p}: not a robot-watchdog split file (no /episodes)")
        keys = sorted(f["episodes"].keys())
        if len(keys) != len(truths):
            raise DatasetError(f"{p}: {len(truths)} ground truths for {len(keys)} episodes")
        for key, gt in zip(keys, truths, strict=True):
            if gt is None:
                continue
            g = f["episodes"][key]
            T, C = g["valid"].shape
            if (gt.T, gt.C) != (T, C):
                raise DatasetError(
                    f"{p}: episode {key}: ground truth is (T={gt.T}, C={gt.C}), "
                    f"the episode (T={T}, C={C})"
                )
            if GROUP in g:
                del g[GROUP]
            _write_group(g.create_group(GROUP), gt)


def read_ground_truth(path: str | os.PathLike[str]) -> list[GroundTruth | None]:
    """The ground truth of every episode of a split file, in episode order (None: absent)."""
    import h5py

    p = Path(path)
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise DatasetError(f"{p}: truncated or not an HDF5 file ({exc})") from None
    with f:
        if "episodes" not in f:
            raise DatasetError(f"{p}: not a robot-watchdog split file (no /episodes)")
        out: list[GroundTruth | None] = []
        for key in sorted(f["episodes"].keys()):
            g = f["episodes"][key]
            out.append(_read_group(g[GROUP], f"{p}: episode {key}") if GROUP in g else None)
        return out
