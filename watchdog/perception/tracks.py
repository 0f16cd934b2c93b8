"""Shared track types and the one degenerate-mask rule every tracker backend uses (paper B.1).

Conventions (all backends)::

    frames     (T, H, W, 3) uint8 RGB
    boxes      (C, 4)       float64 pixel boxes (x1, y1, x2, y2), x = column, y = row
    raw        (T, C, 2)    float64 measured centroids, NaN where the mask degenerated
    positions  (T, C, 2)    float64 filled centroids (never NaN)
    valid      (T, C)       bool, False where the mask degenerated

Fill rule, in :func:`fill_tracks`: the project's one causal rule
(:func:`watchdog.core.episode.forward_fill`). When an entity's mask degenerates (empty support) its
last valid centroid is carried forward with validity 0; before its first valid step (and
throughout for an entity never seen) it is zeros with validity 0.

Departure from the paper (B.1): B.1 replaces a gap by the straight line to the re-appearance
centroid and back-fills a leading gap, which uses frames after t. That survives only as
:func:`interpolate_gaps`, an explicitly offline, non-causal tool for plots; no tracker output
and no scoring path uses it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from watchdog.core.episode import forward_fill
from watchdog.core.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Tracks:
    """Per-entity tracks of one video.

    Attributes:
        positions: (T, C, 2) causally filled centroids in pixels (see :func:`fill_tracks`).
        valid: (T, C) bool, False where the entity's mask degenerated.
        raw: (T, C, 2) measured centroids, NaN where invalid.
        boxes: (T, C, 4) tracked boxes (x1, y1, x2, y2), NaN where invalid; None if the
            backend has no boxes.
        backend: Tracker name.
        seconds_per_frame: Mean wall time per frame of the tracking loop.
        info: JSON-serialisable extras (backend settings, per-entity notes).
    """

    positions: np.ndarray
    valid: np.ndarray
    raw: np.ndarray
    boxes: np.ndarray | None
    backend: str
    seconds_per_frame: float
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def T(self) -> int:
        return int(self.positions.shape[0])

    @property
    def C(self) -> int:
        return int(self.positions.shape[1])


def fill_tracks(raw: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The causal fill rule (:func:`watchdog.core.episode.forward_fill`) with input checks.

    Args:
        raw: (T, C, 2) centroids; entries where ``valid`` is False (or non-finite) are ignored.
        valid: (T, C) bool.

    Returns:
        (T, C, 2) float64, finite everywhere: last valid centroid held over a gap, zeros before
        the first valid step.
    """
    raw, ok = _check_raw(raw, valid, "fill_tracks")
    return forward_fill(raw, ok)


def interpolate_gaps(raw: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Offline, NON-CAUSAL B.1 fill, for plots only: never feed it to a detector.

    Interior gaps become the straight line between the last valid centroid before and the
    first after (which a live monitor cannot know yet), a leading gap takes the first valid
    centroid, a trailing gap holds the last, and an entity never seen is zeros.

    Args:
        raw: (T, C, 2) centroids; entries where ``valid`` is False (or non-finite) are ignored.
        valid: (T, C) bool.

    Returns:
        (T, C, 2) float64, finite everywhere.
    """
    raw, ok = _check_raw(raw, valid, "interpolate_gaps")
    T, C = ok.shape
    out = np.zeros((T, C, 2), dtype=np.float64)
    t_all = np.arange(T, dtype=np.float64)
    for c in range(C):
        idx = np.flatnonzero(ok[:, c])
        if idx.size == 0:
            continue
        for k in range(2):  # np.interp holds the end values outside [idx[0], idx[-1]]
            out[:, c, k] = np.interp(t_all, idx.astype(np.float64), raw[idx, c, k])
    return out


def _check_raw(raw: np.ndarray, valid: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    raw = np.asarray(raw, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if raw.ndim != 3 or raw.shape[2] != 2 or valid.shape != raw.shape[:2]:
        raise ConfigError(
            f"{what}: raw must be (T, C, 2) and valid (T, C), got {raw.shape} and {valid.shape}"
        )
    return raw, valid & np.isfinite(raw).all(-1)


def mask_centroids(
    masks: np.ndarray, min_pixels: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid, pixel count and box of each mask; degenerate masks give NaN.

    Args:
        masks: (C, H, W) bool (or anything where > 0 means inside).
        min_pixels: A mask with fewer pixels is degenerate (empty support).

    Returns:
        centroids (C, 2) (x, y) pixels with NaN for degenerate masks, counts (C,) int64,
        boxes (C, 4) (x1, y1, x2 + 1, y2 + 1) with NaN for degenerate masks.
    """
    m = np.asarray(masks) > 0
    C = m.shape[0]
    cent = np.full((C, 2), np.nan)
    boxes = np.full((C, 4), np.nan)
    counts = m.reshape(C, -1).sum(1).astype(np.int64)
    for c in range(C):
        if counts[c] < max(1, min_pixels):
            continue
        ys, xs = np.nonzero(m[c])
        cent[c] = (xs.mean(), ys.mean())
        boxes[c] = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    return cent, counts, boxes


def entity_masks(entity_image: np.ndarray, C: int) -> np.ndarray:
    """(C, H, W) bool masks from an (H, W) int entity-index image (-1 = no entity)."""
    e = np.asarray(entity_image)
    return e[None] == np.arange(C)[:, None, None]


def finalize(
    raw: np.ndarray,
    valid: np.ndarray,
    *,
    backend: str,
    seconds_per_frame: float,
    boxes: np.ndarray | None = None,
    interpolate: bool = False,
    info: dict[str, Any] | None = None,
) -> Tracks:
    """Build :class:`Tracks` from measured centroids, applying :func:`fill_tracks`.

    ``interpolate=True`` applies the offline, non-causal :func:`interpolate_gaps` instead, for
    plots only; such positions must not be scored (detectors ignore positions at invalid steps,
    so they would not change a score, but the episode would no longer follow the one rule).
    """
    raw = np.asarray(raw, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool) & np.isfinite(raw).all(-1)
    raw = np.where(valid[..., None], raw, np.nan)
    if boxes is not None:
        boxes = np.where(valid[..., None], np.asarray(boxes, dtype=np.float64), np.nan)
    return Tracks(
        positions=(interpolate_gaps if interpolate else fill_tracks)(raw, valid),
        valid=valid,
        raw=raw,
        boxes=boxes,
        backend=backend,
        seconds_per_frame=float(seconds_per_frame),
        info=dict(info or {}),
    )


# ----------------------------------------------------------------------------- input checks
def check_frames(frames: Any, what: str = "frames") -> np.ndarray:
    """(T, H, W, 3) uint8 RGB, or a one-line :class:`ConfigError`."""
    try:
        arr = np.asarray(frames)
    except Exception as exc:
        raise ConfigError(f"{what}: not an array ({exc})") from None
    if arr.ndim != 4 or arr.shape[-1] != 3 or arr.shape[0] == 0 or min(arr.shape[1:3]) <= 0:
        raise ConfigError(f"{what}: must be (T, H, W, 3) RGB with T >= 1, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        if not np.issubdtype(arr.dtype, np.number) or not np.isfinite(arr).all():
            raise ConfigError(f"{what}: must be uint8 RGB, got dtype {arr.dtype}")
        arr = np.clip(arr, 0, 255).astype(np.uint8)
    return arr


def check_boxes(
    boxes: Any,
    image_size: tuple[int, int],
    present: Any = None,
    names: Sequence[str] | None = None,
    what: str = "boxes",
) -> tuple[np.ndarray, np.ndarray]:
    """Validate initial boxes for a tracker.

    Args:
        boxes: (C, 4) pixel boxes (x1, y1, x2, y2).
        image_size: (H, W) of the frames.
        present: (C,) bool, entities that have a box (rows of the others are ignored and may be
            NaN); default all.
        names: Entity names for the error messages.

    Returns:
        boxes (C, 4) float64 clipped to the image (absent rows NaN), present (C,) bool.

    Raises:
        ConfigError: a present row is non-finite, degenerate (x2 <= x1 or y2 <= y1) or
            entirely outside the image.
    """
    try:
        b = np.array(boxes, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{what}: not numeric ({exc})") from None
    if b.ndim != 2 or b.shape[1] != 4 or b.shape[0] == 0:
        raise ConfigError(f"{what}: must be (C, 4) (x1, y1, x2, y2), got shape {b.shape}")
    C = b.shape[0]
    p = np.ones(C, bool) if present is None else np.asarray(present, dtype=bool).reshape(-1)
    if p.shape != (C,):
        raise ConfigError(f"{what}: present must have {C} entries, got {p.shape}")
    H, W = image_size
    for c in np.flatnonzero(p).tolist():
        name = names[c] if names is not None and c < len(names) else str(c)
        x1, y1, x2, y2 = b[c]
        if not np.isfinite(b[c]).all():
            raise ConfigError(
                f"{what}: box of {name!r} has a non-finite coordinate {b[c].tolist()}"
            )
        if x2 <= x1 or y2 <= y1:
            raise ConfigError(f"{what}: box of {name!r} is degenerate {b[c].tolist()}")
        if x2 <= 0 or y2 <= 0 or x1 >= W or y1 >= H:
            raise ConfigError(
                f"{what}: box of {name!r} {b[c].tolist()} lies outside the {W}x{H} image"
            )
    b[p] = np.clip(b[p], 0, [W, H, W, H])
    b[~p] = np.nan
    return b, p
