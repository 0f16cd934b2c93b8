"""Episode dataset files: one HDF5 file per split, written atomically, read lazily.

Schema (``schema_version`` 1)::

    /                         attrs: schema="robot-watchdog/episodes", schema_version=1,
                                     task, entity_names (JSON list), n_episodes, meta (JSON)
    /episodes/<NNNNNN>/       one group per episode, in order; attrs:
                                     episode_id, failure, benign (JSON list), onset_step (-1 = None),
                                     fps, seed (JSON int or null), image_size (H, W), meta (JSON)
        positions        (T, C, 2) float64
        valid            (T, C)    bool
        labels           (T,)      int8
        entity_classes   (C,)      int64
        world_positions  (T, C, 3) float64   optional
        actions          (T, A)    float64   optional
        proprio          (T, P)    float64   optional

A dataset directory holds ``train.h5``, ``calib.h5`` and ``test.h5`` (``fit`` uses train,
``calibrate`` calib, ``evaluate`` test) and a ``manifest.json``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from watchdog.core.episode import Episode, EpisodeError
from watchdog.core.errors import DatasetError
from watchdog.io.atomic import atomic_path

SCHEMA = "robot-watchdog/episodes"
SCHEMA_VERSION = 1
SPLITS = ("train", "calib", "test")
_REQUIRED = ("positions", "valid", "labels", "entity_classes")
_OPTIONAL = ("world_positions", "actions", "proprio")


def write_split(
    path: str | os.PathLike[str], episodes: Iterable[Episode], *, meta: dict[str, Any] | None = None
) -> int:
    """Write ``episodes`` (one task) to HDF5 file ``path`` atomically; return how many.

    The file is built under a temporary name in the same directory and renamed only once
    complete, so no half-written file ever has the final name.
    """
    path = Path(path)
    n = 0
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["schema"] = SCHEMA
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["meta"] = json.dumps(meta or {}, sort_keys=True)
        grp = f.create_group("episodes")
        task: str | None = None
        names: tuple[str, ...] | None = None
        for ep in episodes:
            if task is None:
                task, names = ep.task, ep.entity_names
            elif (ep.task, ep.entity_names) != (task, names):
                raise DatasetError(
                    f"{path}: episode {ep.episode_id!r} has task {ep.task!r} entities "
                    f"{list(ep.entity_names)}, the file holds {task!r} {list(names or ())}"
                )
            _write_episode(grp.create_group(f"{n:06d}"), ep)
            n += 1
        f.attrs["task"] = task or ""
        f.attrs["entity_names"] = json.dumps(list(names or ()))
        f.attrs["n_episodes"] = n
    return n


def _write_episode(g: h5py.Group, ep: Episode) -> None:
    g.attrs["episode_id"] = ep.episode_id
    g.attrs["failure"] = ep.failure
    g.attrs["benign"] = json.dumps(list(ep.benign))
    g.attrs["onset_step"] = -1 if ep.onset_step is None else ep.onset_step
    g.attrs["fps"] = ep.fps
    g.attrs["seed"] = json.dumps(ep.seed)
    g.attrs["image_size"] = np.asarray(ep.image_size, dtype=np.int64)
    g.attrs["meta"] = json.dumps(dict(ep.meta), sort_keys=True)
    for name in (*_REQUIRED, *_OPTIONAL):
        arr = getattr(ep, name)
        if arr is not None:
            g.create_dataset(name, data=arr, compression="gzip", compression_opts=4, shuffle=True)


class EpisodeFile:
    """Lazy reader of one split file: ``len``, indexing and iteration load one episode at a time.

    Use as a context manager, or rely on the iterator, which closes the file at its end::

        with EpisodeFile("data/test.h5") as f:
            for ep in f: ...
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise DatasetError(f"{self.path}: no such dataset file")
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as exc:
            raise DatasetError(f"{self.path}: truncated or not an HDF5 file ({exc})") from None
        a = self._f.attrs
        schema = a.get("schema")
        if schema != SCHEMA:
            self._f.close()
            raise DatasetError(
                f"{self.path}: not a robot-watchdog episode file (schema {schema!r})"
            )
        version = a.get("schema_version", None)
        if version is None or int(version) != SCHEMA_VERSION:
            self._f.close()
            raise DatasetError(
                f"{self.path}: schema_version {version} is not supported (expected {SCHEMA_VERSION})"
            )
        try:
            self.task: str = str(a["task"])
            self.entity_names: tuple[str, ...] = tuple(json.loads(a["entity_names"]))
            self.meta: dict[str, Any] = json.loads(a["meta"])
            n = int(a["n_episodes"])
            self._keys = sorted(self._f["episodes"].keys())
        except (KeyError, ValueError, TypeError) as exc:  # JSONDecodeError is a ValueError
            self._f.close()
            raise DatasetError(f"{self.path}: missing or invalid root field ({exc})") from None
        if len(self._keys) != n:
            self._f.close()
            raise DatasetError(
                f"{self.path}: header says {n} episodes, file holds {len(self._keys)} (truncated?)"
            )

    def __len__(self) -> int:
        return len(self._keys)

    def __getitem__(self, i: int) -> Episode:
        if not -len(self) <= i < len(self):
            raise IndexError(f"{self.path}: episode index {i} out of range ({len(self)} episodes)")
        key = self._keys[i]
        try:
            g = self._f["episodes"][key]
            return self._read_episode(g, key)
        except DatasetError:
            raise
        except (KeyError, OSError, ValueError, TypeError) as exc:  # a field of the wrong type
            raise DatasetError(f"{self.path}: episode {key}: unreadable ({exc})") from None

    def _read_episode(self, g: h5py.Group, key: str) -> Episode:
        for name in _REQUIRED:
            if name not in g:
                raise DatasetError(f"{self.path}: episode {key}: missing field {name!r}")
        arrays = {name: g[name][()] for name in (*_REQUIRED, *_OPTIONAL) if name in g}
        T = arrays["positions"].shape[0]
        for name in ("valid", "labels", *_OPTIONAL):
            if name in arrays and arrays[name].shape[0] != T:
                raise DatasetError(
                    f"{self.path}: episode {key}: {name!r} has {arrays[name].shape[0]} steps, positions have {T}"
                )
        a = g.attrs
        onset = int(a["onset_step"])
        try:
            return Episode(
                task=self.task,
                entity_names=self.entity_names,
                image_size=tuple(int(v) for v in a["image_size"]),  # type: ignore[arg-type]
                fps=float(a["fps"]),
                failure=str(a["failure"]),
                benign=tuple(json.loads(a["benign"])),
                onset_step=None if onset < 0 else onset,
                seed=json.loads(a["seed"]),
                episode_id=str(a["episode_id"]),
                meta=json.loads(a["meta"]),
                root=str(self.path.parent.resolve()),
                **arrays,
            )
        except EpisodeError as exc:
            raise DatasetError(f"{self.path}: {exc}") from None

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self[i]

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> EpisodeFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def iter_episodes(path: str | os.PathLike[str]) -> Iterator[Episode]:
    """Iterate a split file lazily, closing it at the end."""
    with EpisodeFile(path) as f:
        yield from f


def load_split(path: str | os.PathLike[str]) -> list[Episode]:
    """All episodes of one split file."""
    return list(iter_episodes(path))


def is_native(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a native dataset directory (split .h5 files) or a native .h5 file."""
    p = Path(path)
    if p.is_dir():
        return any((p / f"{s}.h5").is_file() for s in SPLITS)
    if not p.is_file():
        return False
    try:
        with h5py.File(p, "r") as f:
            return bool(f.attrs.get("schema") == SCHEMA)
    except OSError:
        return p.suffix in (
            ".h5",
            ".hdf5",
        )  # a broken native file: let EpisodeFile name the problem


def resolve_split(path: str | os.PathLike[str], split: str) -> Path:
    """``DIR`` -> ``DIR/<split>.h5``; a file path is returned as is."""
    p = Path(path)
    if p.is_dir():
        f = p / f"{split}.h5"
        if not f.is_file():
            raise DatasetError(f"{p}: dataset directory has no {split}.h5")
        return f
    if not p.exists():
        raise DatasetError(f"{p}: no such dataset file or directory")
    return p
