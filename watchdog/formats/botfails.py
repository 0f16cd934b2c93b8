"""The BotFails layout: LeRobot v2.x datasets grouped by split, with per-step label CSVs.

::

    BOTFAILS/
      normal_train/<task>_expert/     LeRobot datasets of nominal demonstrations -> train (+ calib)
      test/<task>_anomaly/            LeRobot datasets with failures              -> test
      labels/<task>_anomaly/episode_NNNNNN_labels.csv   one 0/1 value per step

A label CSV may have a header row and several columns: the column named ``label`` (or
``labels``, ``anomaly``, ``is_anomaly``, ``failure``, ``y``) is used, else the last one.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np

from watchdog.core.errors import DatasetError

#: Folder names of the layout and the split (or train pool) each maps to.
GROUPS = {"normal_train": "train-pool", "train": "train-pool", "test": "test", "calib": "calib"}
_TASK_SUFFIX = re.compile(r"_(expert|experts|anomaly|anomalies|normal|nominal|failure|failures)$")
_LABEL_HEADERS = ("label", "labels", "anomaly", "is_anomaly", "failure", "y")


@dataclasses.dataclass(frozen=True)
class Member:
    """One LeRobot dataset inside a BotFails root (or a standalone one inside the layout)."""

    path: Path
    group: str  # "train-pool", "test", "calib" or "" (unknown)
    task: str
    labels_dir: Path | None


def task_from_dirname(name: str) -> str:
    """``pick_place_expert`` -> ``pick_place``; names without a known suffix are kept."""
    return _TASK_SUFFIX.sub("", name) or name


def _is_lerobot_dir(p: Path) -> bool:
    return (p / "meta").is_dir() or (p / "data").is_dir()


def is_root(path: Path) -> bool:
    """Whether ``path`` is a BotFails root: a ``normal_train/`` or ``test/`` of LeRobot datasets."""
    p = Path(path)
    if not p.is_dir() or _is_lerobot_dir(p):
        return False
    return any(
        (p / g).is_dir() and any(_is_lerobot_dir(d) for d in (p / g).iterdir() if d.is_dir())
        for g in GROUPS
    )


def labels_dir_for(dataset: Path) -> Path | None:
    """The label folder of one dataset: ``<ds>/labels/`` or ``<root>/labels/<ds.name>/``."""
    inside = dataset / "labels"
    if inside.is_dir():
        return inside
    beside = dataset.parent.parent / "labels" / dataset.name
    if dataset.parent.name in GROUPS and beside.is_dir():
        return beside
    return None


def member_of(dataset: Path) -> Member:
    """Describe a single LeRobot dataset directory, using the layout if it sits in one."""
    dataset = Path(dataset)
    group = GROUPS.get(dataset.parent.name, "")
    return Member(dataset, group, task_from_dirname(dataset.name), labels_dir_for(dataset))


def members(root: Path) -> list[Member]:
    """Every LeRobot dataset of a BotFails root, in (group, name) order."""
    root = Path(root)
    out = []
    for g in GROUPS:
        d = root / g
        if not d.is_dir():
            continue
        for ds in sorted(x for x in d.iterdir() if x.is_dir() and _is_lerobot_dir(x)):
            out.append(member_of(ds))
    if not out:
        raise DatasetError(f"{root}: no LeRobot datasets under normal_train/ or test/")
    return out


def label_csv_path(labels_dir: Path, episode_index: int) -> Path:
    return labels_dir / f"episode_{episode_index:06d}_labels.csv"


def _value(tok: str, where: str, row: int) -> int:
    t = tok.strip().strip('"').lower()
    if t in ("1", "1.0", "true", "yes"):
        return 1
    if t in ("0", "0.0", "false", "no"):
        return 0
    raise DatasetError(f"{where}: row {row}: value {tok.strip()!r} is not 0/1")


def read_label_csv(path: Path, length: int | None = None, episode: object = None) -> np.ndarray:
    """(T,) int8 step labels from one CSV; checked against the episode's ``length`` if given."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read label file ({exc.strerror or exc})") from None
    rows = [re.split(r"[,;\t ]+", ln.strip()) for ln in lines if ln.strip()]
    if not rows:
        raise DatasetError(f"{path}: label file is empty")
    col = -1
    first = rows[0]
    try:
        for t in first:
            _value(t, "", 0)
        header = False
    except DatasetError:
        header = True
    if header:
        names = [t.strip().strip('"').lower() for t in first]
        col = next((names.index(h) for h in _LABEL_HEADERS if h in names), len(names) - 1)
        rows = rows[1:]
    start = 2 if header else 1
    values = []
    for i, r in enumerate(rows):
        idx = col if col >= 0 else len(r) - 1
        if idx >= len(r):
            raise DatasetError(f"{path}: row {start + i}: has {len(r)} columns, expected {idx + 1}")
        values.append(_value(r[idx], str(path), start + i))
    labels = np.asarray(values, dtype=np.int8)
    if length is not None and labels.shape[0] != length:
        what = f"episode {episode}" if episode is not None else "the episode"
        raise DatasetError(f"{path}: {labels.shape[0]} label rows, {what} has {length} steps")
    return labels
