"""Where entity tracks come from when a dataset has no track columns: the perception hook.

A LeRobot or robomimic dataset recorded on a real robot has videos, not the (T, C, 2) entity
centroids the detectors need. Those come from the perception pipeline (a later feature). Until a
provider is registered, :func:`tracks_from_perception` raises a one-line
:class:`~watchdog.core.errors.NotAvailableError` that names the dataset and says what to run.

A perception module registers itself with::

    from watchdog.formats.tracks import Tracks, set_track_provider

    def track(request: TrackRequest) -> Tracks: ...
    set_track_provider(track)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.errors import DatasetError, NotAvailableError


@dataclasses.dataclass(frozen=True)
class VideoRef:
    """One camera's video of one episode: ``path`` from ``from_timestamp`` to ``to_timestamp`` (s)."""

    path: Path
    from_timestamp: float = 0.0
    to_timestamp: float | None = None


@dataclasses.dataclass(frozen=True)
class TrackRequest:
    """What a track provider gets for one episode.

    Attributes:
        dataset: The dataset directory or file.
        episode_index: Index of the episode inside the dataset.
        episode_id: The id the episode will carry.
        length: T, the number of steps the tracks must have.
        fps: Recording rate.
        task: Task name.
        videos: Camera key -> video of this episode (may be empty, e.g. for robomimic).
        extra: Format-specific details (e.g. the robomimic demo name).
    """

    dataset: Path
    episode_index: int
    episode_id: str
    length: int
    fps: float
    task: str
    videos: Mapping[str, VideoRef] = dataclasses.field(default_factory=dict)
    extra: Mapping[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Tracks:
    """A provider's answer.

    Attributes:
        entity_names: The C entity names (the end-effector included).
        positions: (T, C, 2) pixel centroids (x = column, y = row); NaN where not observed.
        valid: (T, C) bool, or None to mark every finite position valid.
        image_size: (H, W) of the frames the pixels refer to.
        entity_classes: (C,) class indices, or None for 0..C-1.
        source: Recorded in the episode's meta as ``tracks_source``.
    """

    entity_names: tuple[str, ...]
    positions: np.ndarray
    image_size: tuple[int, int]
    valid: np.ndarray | None = None
    entity_classes: np.ndarray | None = None
    source: str = "perception"


TrackProvider = Callable[[TrackRequest], Tracks]
_provider: TrackProvider | None = None


def set_track_provider(provider: TrackProvider | None) -> TrackProvider | None:
    """Register the function that computes tracks from videos; return the previous one."""
    global _provider
    previous, _provider = _provider, provider
    return previous


def get_track_provider() -> TrackProvider | None:
    return _provider


def tracks_from_perception(request: TrackRequest) -> Tracks:
    """Tracks of one episode from the registered provider, checked against ``request.length``.

    Raises:
        NotAvailableError: No provider is registered (the perception pipeline has not run).
    """
    if _provider is None:
        cams = ", ".join(sorted(request.videos)) or "no videos"
        raise NotAvailableError(
            f"{request.dataset}: episode {request.episode_index} has no entity tracks "
            f"(no 'observation.tracks' column; cameras: {cams}); run the perception pipeline on "
            "its videos first (not available in this build) or add the track columns "
            "(see docs/formats.md)"
        )
    tracks = _provider(request)
    pos = np.asarray(tracks.positions, dtype=np.float64)
    if pos.shape != (request.length, len(tracks.entity_names), 2):
        raise DatasetError(
            f"{request.dataset}: episode {request.episode_index}: the track provider returned "
            f"positions of shape {pos.shape}, expected ({request.length}, "
            f"{len(tracks.entity_names)}, 2)"
        )
    return tracks
