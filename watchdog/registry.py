"""Detector names -> classes, imported lazily so that torch loads only for the models that need it.

Each entry names the module that defines the detector; the class is the BaseDetector subclass in
that module whose ``name`` attribute equals the key.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

from .detector import BaseDetector, read_header
from .errors import NotAvailableError, UnknownNameError

DETECTOR_MODULES: dict[str, str] = {
    "tpc": "watchdog.tpc",
    "tpc-proj": "watchdog.tpc",
    "tpc-corr": "watchdog.tpc",
    "ap-rms": "watchdog.trajectory_baselines",
    "ap-frechet": "watchdog.trajectory_baselines",
    "soft-dtw": "watchdog.trajectory_baselines",
    "gnnt": "watchdog.gnnt",
    "gnnt-traj": "watchdog.gnnt",
    "gnnt-transformer-only": "watchdog.gnnt",
    "gnnt-gnn-only": "watchdog.gnnt",
    "gnnt-mlp": "watchdog.gnnt",
    "gnnt-random-edges": "watchdog.gnnt",
    "gnnt-flow": "watchdog.gnnt",
    "ae-recon": "watchdog.learned_baselines",
    "logpzo": "watchdog.learned_baselines",
    "lopo": "watchdog.learned_baselines",
    "fidel": "watchdog.fidel",
}


def detector_names() -> list[str]:
    return list(DETECTOR_MODULES)


def detector_class(name: str) -> type[BaseDetector]:
    """The class registered under ``name``."""
    if name not in DETECTOR_MODULES:
        raise UnknownNameError(f"unknown detector {name!r}; known: {', '.join(DETECTOR_MODULES)}")
    try:
        module = importlib.import_module(DETECTOR_MODULES[name])
    except ImportError as exc:
        raise NotAvailableError(f"detector {name!r} needs a missing dependency: {exc}") from None
    for obj in vars(module).values():
        if isinstance(obj, type) and issubclass(obj, BaseDetector) and obj.name == name:
            return obj
    raise NotAvailableError(f"detector {name!r} is not implemented in {DETECTOR_MODULES[name]}")


def make_detector(name: str, preset: str | None = None, **params: Any) -> BaseDetector:
    """An unfitted detector; ``preset`` selects a named hyperparameter set where one exists."""
    cls = detector_class(name)
    if preset is not None:
        return cls.from_preset(preset, **params)
    return cls(**params)


def load_detector(path: str | os.PathLike[str]) -> BaseDetector:
    """Load a saved model directory, whichever detector it holds."""
    header = read_header(Path(path))
    return detector_class(header["name"]).load(path)
