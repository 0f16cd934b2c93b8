"""Tracker protocol: frames plus initial boxes give per-entity centroids and validity (B.1).

Backends (see :func:`make_tracker`):

* ``oracle``: centroids of the simulator's per-frame segmentation masks.
* ``opencv``: classical, weight-free (:mod:`watchdog.perception.trackers.opencv`).
* ``sam2``: the sam2 package's video predictor (:mod:`watchdog.perception.trackers.sam2`).

Every backend hands its per-frame measurements to :func:`~watchdog.perception.tracks.finalize`,
so a degenerate mask is treated the same way everywhere: the one causal fill rule of
:func:`~watchdog.core.episode.forward_fill` (last valid centroid carried forward with validity 0,
zeros before the first valid frame; no interpolation across a gap, which would need the frame of
the reappearance).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from watchdog.core.errors import ConfigError
from watchdog.perception.tracks import (
    Tracks,
    check_boxes,
    check_frames,
    entity_masks,
    finalize,
    mask_centroids,
)


@runtime_checkable
class Tracker(Protocol):
    """Anything with ``name`` and ``track(frames, boxes, present) -> Tracks``."""

    name: str

    def track(
        self, frames: np.ndarray, boxes: np.ndarray, present: np.ndarray | None = None
    ) -> Tracks:
        """Track C entities.

        Args:
            frames: (T, H, W, 3) uint8 RGB.
            boxes: (C, 4) frame-0 pixel boxes (x1, y1, x2, y2).
            present: (C,) bool; entities without a detection (False) are never valid.

        Returns:
            :class:`Tracks` with positions (T, C, 2) and valid (T, C).
        """
        ...


class OracleTracker:
    """Mask centroids of the simulator's segmentation (the ground truth of the sim).

    Args:
        entity_images: (T, H, W) int entity index per pixel (-1: no entity).
        n_entities: C (default: the boxes' count at ``track`` time).
        min_pixels: Smaller masks are degenerate (the rollout's ``min_mask_pixels``).
        interpolate: Offline, non-causal B.1 interpolation over gaps, for plots only (default
            False: the causal fill rule, as ``sim_tasks.rollout``'s positions).
    """

    name = "oracle"

    def __init__(
        self,
        entity_images: np.ndarray,
        *,
        min_pixels: int = 4,
        interpolate: bool = False,
    ) -> None:
        e = np.asarray(entity_images)
        if e.ndim != 3 or not np.issubdtype(e.dtype, np.integer):
            raise ConfigError(
                f"oracle tracker: entity_images must be (T, H, W) integers, got shape {e.shape} "
                f"dtype {e.dtype}"
            )
        self.entity_images = e
        self.min_pixels = int(min_pixels)
        self.interpolate = bool(interpolate)

    def track(
        self, frames: np.ndarray, boxes: np.ndarray, present: np.ndarray | None = None
    ) -> Tracks:
        frames = check_frames(frames)
        T, H, W = frames.shape[:3]
        if self.entity_images.shape != (T, H, W):
            raise ConfigError(
                f"oracle tracker: segmentation is {self.entity_images.shape}, frames are "
                f"{(T, H, W)}"
            )
        b, p = check_boxes(boxes, (H, W), present)
        C = b.shape[0]
        t0 = time.perf_counter()
        raw = np.full((T, C, 2), np.nan)
        out_boxes = np.full((T, C, 4), np.nan)
        for t in range(T):
            cent, _, bx = mask_centroids(entity_masks(self.entity_images[t], C), self.min_pixels)
            raw[t], out_boxes[t] = cent, bx
        valid = np.isfinite(raw).all(-1) & p[None]
        return finalize(
            raw,
            valid,
            backend=self.name,
            seconds_per_frame=(time.perf_counter() - t0) / T,
            boxes=out_boxes,
            interpolate=self.interpolate,
        )


def names_or_index(names: Sequence[str] | None, C: int) -> list[str]:
    return list(names) if names is not None else [str(c) for c in range(C)]
