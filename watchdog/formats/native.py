"""The native format (:mod:`watchdog.io.dataset`) seen through the formats interface.

A native dataset is a directory of ``train.h5``/``calib.h5``/``test.h5`` or one such file. A
single file's split is its root ``meta["split"]``, else its name if that is a split name, else
the split policy decides per episode.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from watchdog.core.episode import Episode
from watchdog.core.errors import DatasetError
from watchdog.formats._common import (
    SPLITS,
    Pending,
    canonical_split,
    episodes_to_pending,
)
from watchdog.io.atomic import atomic_path
from watchdog.io.dataset import EpisodeFile, write_split


def files(path: Path) -> list[tuple[str | None, Path]]:
    """(split or None, file) of a native directory or file."""
    p = Path(path)
    if p.is_dir():
        out: list[tuple[str | None, Path]] = [
            (s, p / f"{s}.h5") for s in SPLITS if (p / f"{s}.h5").is_file()
        ]
        if not out:
            raise DatasetError(f"{p}: no train.h5, calib.h5 or test.h5 in this directory")
        return out
    if not p.is_file():
        raise DatasetError(f"{p}: no such dataset file or directory")
    with EpisodeFile(p) as ef:
        split = canonical_split(ef.meta.get("split")) or canonical_split(p.stem)
    return [(split, p)]


def scan(path: Path, *, task: str | None = None) -> list[Pending]:
    out: list[Pending] = []
    for split, f in files(path):
        with EpisodeFile(f) as ef:
            if task is not None and ef.task != task:
                continue
            out.extend(episodes_to_pending(list(ef), split))
    if not out:
        raise DatasetError(f"{path}: no episodes" + (f" of task {task!r}" if task else ""))
    return out


def write(
    splits: Mapping[str, Sequence[Episode]],
    dst: Path,
    *,
    overwrite: bool = False,
    meta: Mapping[str, Any] | None = None,
    **_: Any,
) -> dict[str, Any]:
    """Write a native dataset directory (one .h5 per non-empty split), atomically as a whole."""
    dst = Path(dst)
    counts: dict[str, int] = {}
    with atomic_path(dst, overwrite=overwrite, directory=True) as tmp:
        for s in SPLITS:
            eps = list(splits.get(s, ()))
            if eps:
                counts[s] = write_split(tmp / f"{s}.h5", eps, meta={**(meta or {}), "split": s})
    return {"path": str(dst), "episodes": sum(counts.values()), "splits": counts}
