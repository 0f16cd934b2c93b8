"""Video trackers (paper B.1): frames and initial boxes in, centroids and validity out
(``oracle``, ``opencv``, ``sam2``).

The name -> backend table lives here, above the backends. Importing a backend module is light: each
loads its heavy dependency (OpenCV, sam2 and torch) only when built.
"""

from __future__ import annotations

from typing import Any

from watchdog.core.errors import UnknownNameError
from watchdog.perception.trackers.base import OracleTracker, Tracker
from watchdog.perception.trackers.opencv import OpenCVTracker
from watchdog.perception.trackers.sam2 import SAM2Tracker

TRACKERS = ("oracle", "opencv", "sam2")


def make_tracker(name: str, **kwargs: Any) -> Tracker:
    """Build a tracker by name (``oracle``, ``opencv``, ``sam2``) with backend arguments.

    Raises:
        UnknownNameError: unknown ``name``.
        NotAvailableError: the backend's optional dependency or checkpoint is missing.
    """
    if name == "oracle":
        return OracleTracker(**kwargs)
    if name == "opencv":
        return OpenCVTracker(**kwargs)
    if name == "sam2":
        return SAM2Tracker(**kwargs)
    raise UnknownNameError(f"unknown tracker {name!r}; known: {', '.join(TRACKERS)}")
