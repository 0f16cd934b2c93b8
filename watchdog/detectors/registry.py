"""Detector names -> classes, imported lazily so that torch loads only for the models that need it.

Each entry names the module that defines the detector; the class is the BaseDetector subclass in
that module whose ``name`` attribute equals the key.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from watchdog.core.errors import (
    ConfigError,
    DatasetError,
    NotAvailableError,
    UnknownNameError,
    WatchdogError,
)
from watchdog.core.params import validate
from watchdog.detectors.base import BaseDetector, read_header

DETECTOR_MODULES: dict[str, str] = {
    "tpc": "watchdog.detectors.tpc",
    "tpc-proj": "watchdog.detectors.tpc",
    "tpc-corr": "watchdog.detectors.tpc",
    "tpc-time": "watchdog.detectors.tpc_time",
    "ap-rms": "watchdog.detectors.trajectory",
    "ap-frechet": "watchdog.detectors.trajectory",
    "soft-dtw": "watchdog.detectors.trajectory",
    "gnnt": "watchdog.detectors.gnnt.detector",
    "gnnt-traj": "watchdog.detectors.gnnt.detector",
    "gnnt-transformer-only": "watchdog.detectors.gnnt.detector",
    "gnnt-gnn-only": "watchdog.detectors.gnnt.detector",
    "gnnt-mlp": "watchdog.detectors.gnnt.detector",
    "gnnt-random-edges": "watchdog.detectors.gnnt.detector",
    "gnnt-flow": "watchdog.detectors.gnnt.detector",
    "ae-recon": "watchdog.detectors.learned",
    "logpzo": "watchdog.detectors.learned",
    "lopo": "watchdog.detectors.learned",
    "fidel": "watchdog.detectors.fidel",
    "fuse": "watchdog.detectors.fusion",
}


#: Entry-point group through which an installed package registers its own detectors, e.g.
#: ``[project.entry-points."watchdog.detectors"] my-det = "my_pkg.module:MyDetector"``; the
#: object must be a BaseDetector subclass whose ``name`` is the entry point's name. Built-in
#: names take precedence over a plugin's.
ENTRY_POINT_GROUP = "watchdog.detectors"


def _plugins() -> dict[str, importlib.metadata.EntryPoint]:
    eps = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    return {ep.name: ep for ep in eps if ep.name not in DETECTOR_MODULES}


def detector_names() -> list[str]:
    return list(DETECTOR_MODULES) + sorted(_plugins())


def _plugin_class(name: str, ep: importlib.metadata.EntryPoint) -> type[BaseDetector]:
    where = f"detector {name!r} (entry point {ep.value!r} of group {ENTRY_POINT_GROUP!r})"
    try:
        obj = ep.load()
    except ImportError as exc:
        raise NotAvailableError(f"{where} cannot be imported: {exc}") from None
    if not (isinstance(obj, type) and issubclass(obj, BaseDetector)) or obj.name != name:
        raise ConfigError(f"{where}: not a BaseDetector subclass whose name is {name!r}")
    return obj


def detector_class(name: str) -> type[BaseDetector]:
    """The class registered under ``name`` (built in, or a ``watchdog.detectors`` entry point)."""
    if name not in DETECTOR_MODULES:
        plugins = _plugins()
        if name in plugins:
            return _plugin_class(name, plugins[name])
        known = ", ".join([*DETECTOR_MODULES, *sorted(plugins)])
        raise UnknownNameError(f"unknown detector {name!r}; known: {known}")
    try:
        module = importlib.import_module(DETECTOR_MODULES[name])
    except ImportError as exc:
        raise NotAvailableError(f"detector {name!r} needs a missing dependency: {exc}") from None
    for obj in vars(module).values():
        if isinstance(obj, type) and issubclass(obj, BaseDetector) and obj.name == name:
            return obj
    raise NotAvailableError(f"detector {name!r} is not implemented in {DETECTOR_MODULES[name]}")


def make_detector(name: str, /, preset: str | None = None, **params: Any) -> BaseDetector:
    """An unfitted detector; ``preset`` selects a named hyperparameter set where one exists.

    ``params`` are checked as :func:`build_detector` checks them.
    """
    return build_detector(name, params, preset=preset)


def build_detector(
    name: str,
    params: Mapping[str, Any] | None = None,
    *,
    preset: str | None = None,
    where: str | None = None,
) -> BaseDetector:
    """An unfitted detector from a parameter mapping (``watchdog fit --params``).

    ``params`` are checked against the class's ``__init__`` signature and annotations
    (:func:`watchdog.core.params.validate`), and a torch detector's ``config`` against its config
    dataclass, so a bad value fails here, before any data is read.

    Args:
        name: A registered detector name.
        params: Constructor arguments (any mapping; a non-mapping is refused in one line).
        preset: A name of ``cls.PRESETS`` (or of a torch detector's presets).
        where: Names the parameters' origin in error messages (default: the detector).

    Raises:
        UnknownNameError: Unknown detector or preset.
        ConfigError: Not a mapping, an unknown parameter, or a value of the wrong type or range.
    """
    cls = detector_class(name)
    where = where or f"detector {name!r}"
    checked = validate(cls, {} if params is None else params, where)
    _validate_config(cls, checked.get("config"), where)
    if preset is not None:
        if "preset" in checked:
            raise ConfigError(f"{where}: give the preset once (preset={preset!r} and in params)")
        det = cls.from_preset(preset, **checked)
    else:
        det = cls(**checked)
    resolve = getattr(det, "resolved_config", None)
    if callable(resolve):  # torch detectors: preset names and config ranges, checked now
        resolve()
    return det


def _validate_config(
    cls: type, config: Any, where: str, error: type[WatchdogError] = ConfigError
) -> None:
    """Type-check the overrides of a detector whose ``config`` fills a dataclass."""
    config_cls = getattr(cls, "config_cls", None)
    if isinstance(config, Mapping) and dataclasses.is_dataclass(config_cls):
        validate(config_cls, config, where, what="config key", error=error)


# Reading a corrupt payload fails in the detector's own loader with whatever numpy, zipfile,
# safetensors or a missing key raises; a model directory is user input, so each becomes one
# line naming the directory.
_CORRUPT = (
    KeyError,
    IndexError,
    TypeError,
    ValueError,
    AttributeError,
    EOFError,
    zipfile.BadZipFile,
)


def load_detector(path: str | os.PathLike[str]) -> BaseDetector:
    """Load a saved model directory, whichever detector it holds.

    Raises:
        DatasetError: Not a model directory, or one whose header, arrays or weights are
            missing, of the wrong type or unreadable (one line naming the file).
    """
    header = read_header(Path(path))
    try:
        cls = detector_class(header["name"])
    except UnknownNameError as exc:
        raise DatasetError(f"{Path(path) / 'detector.json'}: {exc}") from None
    where = f"{Path(path) / 'detector.json'} params"
    _validate_config(cls, header["params"].get("config"), where, DatasetError)
    try:
        return cls.load(path)
    except WatchdogError:
        raise
    except Exception as exc:
        if not isinstance(exc, _corrupt_errors()):
            raise
        raise DatasetError(f"{path}: corrupt {header['name']} model ({_one_line(exc)})") from None


def _corrupt_errors() -> tuple[type[BaseException], ...]:
    try:  # garbled weights.safetensors; the package comes with the torch extra only
        from safetensors import SafetensorError
    except ImportError:
        return _CORRUPT
    return (*_CORRUPT, SafetensorError)


def _one_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0] if lines else ''}"
