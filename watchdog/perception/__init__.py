"""Perception (paper B.1): VLM initialisation, video tracking, tracker-vs-ground-truth comparison.

Two small protocols keep the backends interchangeable:

* :class:`~watchdog.perception.initialisers.base.Initialiser`: frame 0 + task -> one box and labels
  per expected entity (``oracle``, ``qwen3vl``).
* :class:`~watchdog.perception.trackers.base.Tracker`: frames + initial boxes -> centroids (T, C, 2)
  and validity (T, C) (``oracle``, ``opencv``, ``sam2``).

Importing this package is light (NumPy only); OpenCV, torch, transformers and sam2 load inside
the backends that need them.
"""

from __future__ import annotations

from watchdog.perception.initialisers import INITIALISERS, make_initialiser
from watchdog.perception.initialisers.base import Initialisation, Initialiser, OracleInitialiser
from watchdog.perception.trackers import TRACKERS, make_tracker
from watchdog.perception.trackers.base import OracleTracker, Tracker
from watchdog.perception.tracks import Tracks, fill_tracks, finalize, mask_centroids

__all__ = [
    "INITIALISERS",
    "TRACKERS",
    "Initialisation",
    "Initialiser",
    "OracleInitialiser",
    "OracleTracker",
    "Tracker",
    "Tracks",
    "fill_tracks",
    "finalize",
    "make_initialiser",
    "make_tracker",
    "mask_centroids",
]
