"""Initialiser protocol: frame 0 plus the task give one box and labels per expected entity (B.1).

Backends (see :func:`make_initialiser`):

* ``oracle``: boxes of the simulator's segmentation masks of frame 0.
* ``qwen3vl``: Qwen3-VL prompted with the paper's per-task prompt, up to 7 attempts at
  temperatures T_k = 0.10 + (k - 1) * 0.15 (:mod:`watchdog.perception.initialisers.qwen3vl`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from watchdog.core.errors import ConfigError
from watchdog.perception.tracks import entity_masks, mask_centroids


@dataclasses.dataclass(frozen=True)
class Initialisation:
    """Initial boxes of the C entities of one episode.

    Attributes:
        entity_names: (C,) entity names, in the episode's order.
        boxes: (C, 4) float64 pixel boxes (x1, y1, x2, y2); NaN rows for missing entities.
        found: (C,) bool; False flags a missing detection.
        fine_labels, coarse_labels: (C,) labels ("" where missing).
        image_size: (H, W) of frame 0.
        backend: Initialiser name.
        attempts: Model queries made (1 for the oracle).
        info: JSON-serialisable details (per-attempt temperature, response, verdict).
    """

    entity_names: tuple[str, ...]
    boxes: np.ndarray
    found: np.ndarray
    fine_labels: tuple[str, ...]
    coarse_labels: tuple[str, ...]
    image_size: tuple[int, int]
    backend: str
    attempts: int = 1
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def missing(self) -> list[str]:
        """Names of the entities without a detection."""
        return [n for n, f in zip(self.entity_names, self.found, strict=True) if not f]

    def to_json(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "entity_names": list(self.entity_names),
            "boxes": [
                None if not f else [float(v) for v in b]
                for b, f in zip(self.boxes, self.found, strict=True)
            ],
            "fine_labels": list(self.fine_labels),
            "coarse_labels": list(self.coarse_labels),
            "missing": self.missing,
            "attempts": self.attempts,
            "image_size": list(self.image_size),
        }


@runtime_checkable
class Initialiser(Protocol):
    """Anything with ``name`` and ``initialise(frame, task) -> Initialisation``."""

    name: str

    def initialise(
        self, frame: np.ndarray, task: str, entity_names: Sequence[str] | None = None
    ) -> Initialisation:
        """Boxes for ``task``'s entities in ``frame`` ((H, W, 3) uint8 RGB)."""
        ...


def check_frame(frame: Any, what: str = "frame") -> np.ndarray:
    """(H, W, 3) uint8 RGB or a one-line ConfigError."""
    arr = np.asarray(frame)
    if arr.ndim != 3 or arr.shape[2] != 3 or min(arr.shape[:2]) <= 0:
        raise ConfigError(f"{what}: must be (H, W, 3) RGB, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        if not np.issubdtype(arr.dtype, np.number) or not np.isfinite(arr).all():
            raise ConfigError(f"{what}: must be uint8 RGB, got dtype {arr.dtype}")
        arr = np.clip(arr, 0, 255).astype(np.uint8)
    return arr


class OracleInitialiser:
    """Boxes of the simulator's frame-0 segmentation (bounding boxes of each entity's mask).

    Args:
        entity_image: (H, W) int entity index per pixel of frame 0 (-1: no entity), as given by
            ``sim_tasks.rollout(on_frame=...)``.
        entity_names: (C,) names, index order of ``entity_image``.
        min_pixels: A mask with fewer pixels counts as missing.
        classes: Optional (C,) coarse class names for ``coarse_labels``.
    """

    name = "oracle"

    def __init__(
        self,
        entity_image: np.ndarray,
        entity_names: Sequence[str],
        *,
        min_pixels: int = 4,
        classes: Sequence[str] | None = None,
    ) -> None:
        e = np.asarray(entity_image)
        if e.ndim != 2 or not np.issubdtype(e.dtype, np.integer):
            raise ConfigError(
                f"oracle initialiser: entity_image must be an (H, W) integer image, got "
                f"shape {e.shape} dtype {e.dtype}"
            )
        self.entity_image = e
        self.entity_names = tuple(entity_names)
        self.min_pixels = int(min_pixels)
        self.classes = tuple(classes) if classes is not None else self.entity_names

    def initialise(
        self, frame: np.ndarray, task: str, entity_names: Sequence[str] | None = None
    ) -> Initialisation:
        frame = check_frame(frame)
        if frame.shape[:2] != self.entity_image.shape:
            raise ConfigError(
                f"oracle initialiser: frame is {frame.shape[:2]} but the segmentation is "
                f"{self.entity_image.shape}"
            )
        names = self.entity_names
        if entity_names is not None and tuple(entity_names) != names:
            raise ConfigError(
                f"oracle initialiser: entities {list(entity_names)} differ from the "
                f"segmentation's {list(names)}"
            )
        C = len(names)
        _, counts, boxes = mask_centroids(entity_masks(self.entity_image, C), self.min_pixels)
        found = np.isfinite(boxes).all(1)
        return Initialisation(
            entity_names=names,
            boxes=boxes,
            found=found,
            fine_labels=tuple(n if f else "" for n, f in zip(names, found, strict=True)),
            coarse_labels=tuple(k if f else "" for k, f in zip(self.classes, found, strict=True)),
            image_size=(int(frame.shape[0]), int(frame.shape[1])),
            backend=self.name,
            info={"mask_pixels": counts.tolist()},
        )
