"""Dataset formats: native HDF5 splits, LeRobot (v3.0 / v2.x, BotFails layout) and robomimic.

Every format reads into and writes from :class:`~watchdog.core.episode.Episode`, so the same
pipeline trains and scores on real recordings as on simulation::

    detect_format(path)                  -> "native" | "lerobot" | "robomimic"
    read_splits(path)                    -> {"train": [...], "calib": [...], "test": [...]}
    read_dataset(path, split)            -> [Episode, ...] of one split
    write_dataset(episodes, dst, "lerobot")   episodes: {split: [...]} or a plain list
    info_manifest(path)                  -> the ``watchdog info --json`` manifest

Splits of foreign datasets follow one documented policy (:func:`~._common.resolve_splits`, and
``docs/formats.md``). Importing this package is light: pyarrow and OpenCV load only when a
LeRobot dataset or a video is touched.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from watchdog.core.episode import Episode
from watchdog.core.errors import DatasetError, UnknownNameError
from watchdog.formats import botfails, lerobot, native, robomimic
from watchdog.formats._common import SPLITS, Pending, check_split, normalise_splits, resolve_splits
from watchdog.formats.tracks import (
    TrackRequest,
    Tracks,
    VideoRef,
    set_track_provider,
    tracks_from_perception,
)
from watchdog.io.dataset import EpisodeFile, is_native, load_split, resolve_split

__all__ = [
    "FORMATS",
    "SPLITS",
    "Format",
    "TrackRequest",
    "Tracks",
    "VideoRef",
    "detect_format",
    "get_format",
    "info_manifest",
    "read_dataset",
    "read_splits",
    "set_track_provider",
    "tracks_from_perception",
    "write_dataset",
]

PathLike = str | os.PathLike[str]


@dataclasses.dataclass(frozen=True)
class Format:
    """One registered format.

    Attributes:
        name: Registry name (``--from`` / ``--to`` of ``watchdog convert``).
        description: One line for help texts.
        scan: ``scan(path, task=None) -> [Pending]``: every episode, splits not settled.
        write: ``write({split: [Episode]}, dst, overwrite=..., **options) -> summary dict``.
        writes: What ``write`` produces (``"directory"`` or ``"file"``).
    """

    name: str
    description: str
    scan: Callable[..., list[Pending]]
    write: Callable[..., dict[str, Any]]
    writes: str


FORMATS: dict[str, Format] = {
    "native": Format(
        "native",
        "robot-watchdog HDF5 split files (train/calib/test .h5)",
        native.scan,
        native.write,
        "directory",
    ),
    "lerobot": Format(
        "lerobot",
        "LeRobot dataset directory (reads v3.0 and v2.x incl. BotFails; writes v3.0)",
        lerobot.scan,
        lerobot.write,
        "directory",
    ),
    "robomimic": Format(
        "robomimic",
        "robomimic-style HDF5 file (data/demo_i/{obs, actions, states})",
        robomimic.scan,
        robomimic.write,
        "file",
    ),
}


def get_format(name: str) -> Format:
    """The registered format ``name``; UnknownNameError lists the known ones."""
    try:
        return FORMATS[name]
    except KeyError:
        raise UnknownNameError(
            f"unknown dataset format {name!r} (known: {', '.join(FORMATS)})"
        ) from None


def detect_format(path: PathLike) -> str:
    """Which registered format ``path`` is in.

    Raises:
        DatasetError: ``path`` does not exist or is in none of the formats.
    """
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: no such dataset file or directory")
    if is_native(p):
        return "native"
    if p.is_dir():
        if (p / "meta").is_dir() or (p / "data").is_dir() or botfails.is_root(p):
            return "lerobot"
        raise DatasetError(
            f"{p}: not a dataset directory (no train/calib/test .h5, no LeRobot meta/info.json, "
            "no BotFails normal_train/ or test/)"
        )

    if robomimic.is_robomimic_file(p):
        return "robomimic"
    raise DatasetError(f"{p}: not a native, LeRobot or robomimic dataset")


def _scan(path: PathLike, fmt: str | None, task: str | None) -> tuple[str, list[Pending]]:
    p = Path(path)
    found = detect_format(p)
    if fmt is not None and fmt != found:
        get_format(fmt)
        raise DatasetError(f"{p}: is a {found} dataset, not {fmt}")
    return found, get_format(found).scan(p, task=task)


def read_splits(
    path: PathLike,
    *,
    fmt: str | None = None,
    task: str | None = None,
    splits: Sequence[str] = SPLITS,
) -> dict[str, list[Episode]]:
    """Episodes of every split (only those in ``splits`` are built).

    Args:
        path: A dataset in any registered format.
        fmt: Expected format (checked against the detected one); None = detect.
        task: Keep only episodes of this task (needed for a multi-task BotFails root).
        splits: Which splits to build; the others come back empty.
    """
    _, pending = _scan(path, fmt, task)
    resolved = resolve_splits(pending)
    wanted = {check_split(s, path) for s in splits}
    return {s: [p.build() for p in ps] if s in wanted else [] for s, ps in resolved.items()}


def read_dataset(
    path: PathLike, split: str, *, fmt: str | None = None, task: str | None = None
) -> list[Episode]:
    """The episodes of ``split`` of a dataset in any format (what ``load_episodes`` calls).

    Raises:
        DatasetError: The split holds no episodes (the message names what the dataset has).
    """
    s = check_split(split, path)
    found, pending = _scan(path, fmt, task)
    resolved = resolve_splits(pending)
    if not resolved[s]:
        have = {k: len(v) for k, v in resolved.items() if v}
        raise DatasetError(f"{path}: {found} dataset has no {s!r} episodes (it has {have})")
    return [p.build() for p in resolved[s]]


def load_episodes(path: str | os.PathLike[str], split: str) -> list[Episode]:
    """Episodes of ``split`` from a dataset directory, or all episodes of a single file.

    Native datasets (:mod:`watchdog.io.dataset`) are read directly; a path in another supported
    format (LeRobot, robomimic) is detected and read through that format's reader.
    """
    p = Path(path)
    if p.exists() and not is_native(p):
        return read_dataset(p, split)
    return load_split(resolve_split(path, split))


def write_dataset(
    episodes: Mapping[str, Sequence[Episode]] | Sequence[Episode],
    dst: PathLike,
    fmt: str,
    *,
    overwrite: bool = False,
    **options: Any,
) -> dict[str, Any]:
    """Write episodes in format ``fmt`` (atomically); return a summary dict.

    Args:
        episodes: ``{split: [Episode]}`` (split names as in :func:`read_splits`), or a plain
            list, whose splits the policy settles.
        dst: Output directory (native, lerobot) or file (robomimic).
        fmt: A registered format name.
        overwrite: Replace an existing ``dst``.
        options: Format options: lerobot ``videos=True`` and ``video_root`` (base of relative
            video paths in episode meta); robomimic ``video_root`` (base of model file paths).
    """
    f = get_format(fmt)
    by_split = normalise_splits(episodes, dst)
    return f.write(by_split, Path(dst), overwrite=overwrite, **options)


def native_file_manifest(path: PathLike) -> dict[str, Any]:
    """One native split file's entry of the ``watchdog info`` manifest (read without building
    the episodes' arrays): ``{"file", "task", "entity_names", "n_episodes", "meta", "episodes"}``."""
    with EpisodeFile(path) as ef:
        return {
            "file": str(path),
            "task": ef.task,
            "entity_names": list(ef.entity_names),
            "n_episodes": len(ef),
            "meta": ef.meta,
            "episodes": [ep.summary() for ep in ef],
        }


def info_manifest(path: PathLike, *, task: str | None = None) -> dict[str, Any]:
    """The ``watchdog info`` manifest of a dataset in any format.

    Returns:
        ``{"path", "format", "splits": {split: {"file", "task", "entity_names", "n_episodes",
        "meta", "episodes": [Episode.summary(), ...]}}}``; empty splits are left out.
    """
    p = Path(path)
    fmt = detect_format(p)
    manifest: dict[str, Any] = {"path": str(p), "format": fmt, "splits": {}}
    if fmt == "native" and task is None:
        for split, f in native.files(p):
            manifest["splits"][split or f.stem] = native_file_manifest(f)
        return manifest
    for split, eps in read_splits(p, task=task).items():
        if not eps:
            continue
        tasks = sorted({ep.task for ep in eps})
        manifest["splits"][split] = {
            "file": str(p),
            "task": tasks[0] if len(tasks) == 1 else ",".join(tasks),
            "entity_names": list(eps[0].entity_names),
            "n_episodes": len(eps),
            "meta": {"format": fmt},
            "episodes": [ep.summary() for ep in eps],
        }
    return manifest
