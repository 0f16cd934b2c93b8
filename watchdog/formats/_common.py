"""Shared pieces of the dataset formats: the split policy, atomic output, label normalisation.

Nothing here imports pyarrow; it stays importable with the core dependencies only.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.episode import NOMINAL, Episode
from watchdog.core.errors import DatasetError

SPLITS = ("train", "calib", "test")
_SPLIT_ALIASES = {
    "train": "train",
    "training": "train",
    "normal_train": "train",
    "calib": "calib",
    "calibration": "calib",
    "cal": "calib",
    "val": "calib",
    "valid": "calib",
    "validation": "calib",
    "test": "test",
    "testing": "test",
    "eval": "test",
    "evaluation": "test",
}

#: Fractions of the nominal episodes that go to (train, calib, test) when a dataset says
#: nothing about splits.
NOMINAL_FRACTIONS = (0.6, 0.2, 0.2)
#: Fraction of a train-only pool carved out as calib when a dataset names train but no calib.
CALIB_FRACTION = 0.25


def canonical_split(name: object) -> str | None:
    """``"val"`` -> ``"calib"``, ``"training"`` -> ``"train"``, ...; None for unknown names."""
    if not isinstance(name, str):
        return None
    return _SPLIT_ALIASES.get(name.strip().lower())


def check_split(split: str, where: object) -> str:
    s = canonical_split(split)
    if s is None:
        raise DatasetError(f"{where}: unknown split {split!r} (expected one of {list(SPLITS)})")
    return s


@dataclasses.dataclass
class Pending:
    """One episode found in a dataset, before its split is settled and before it is built.

    Attributes:
        episode_id: Unique within the dataset; the split policy ranks episodes by its hash.
        is_failure: Whether the episode has failure steps (failures never go to train/calib
            unless the dataset says so explicitly).
        build: Returns the :class:`Episode` (may be costly: tracks, perception).
        split: The split the dataset itself assigns, or None.
        pool: ``"train"`` when the dataset marks the episode as training data but has no calib
            split (calib is carved from it), else None.
    """

    episode_id: str
    is_failure: bool
    build: Callable[[], Episode]
    split: str | None = None
    pool: str | None = None


def _rank(items: Sequence[Pending]) -> list[Pending]:
    return sorted(items, key=lambda p: hashlib.sha256(p.episode_id.encode()).hexdigest())


def _carve(
    items: list[Pending], fractions: Sequence[float], names: Sequence[str]
) -> dict[str, list[Pending]]:
    """Split ``items`` by rank of the id hash into len(names) parts of the given fractions.

    Every later part gets at least one episode while the first keeps at least one.
    """
    n = len(items)
    counts = [0] * len(names)
    for k in range(1, len(names)):
        c = round(fractions[k] * n)
        counts[k] = max(1, c) if n > len(names) - 1 else c
    while sum(counts[1:]) > n - 1 and n >= 1:
        k = max(range(1, len(names)), key=lambda j: counts[j])
        counts[k] -= 1
    counts[0] = n - sum(counts[1:])
    ranked = _rank(items)
    out: dict[str, list[Pending]] = {}
    start = 0
    order = {id(p): i for i, p in enumerate(items)}
    for name, c in zip(names, counts, strict=True):
        part = ranked[start : start + c]
        start += c
        out[name] = sorted(part, key=lambda p: order[id(p)])
    return out


def resolve_splits(items: Sequence[Pending]) -> dict[str, list[Pending]]:
    """Settle every episode's split (the documented policy, see ``docs/formats.md``).

    1. An explicit split from the dataset is kept.
    2. Episodes in a train-only pool (BotFails ``normal_train/``, a LeRobot ``splits`` entry that
       names train but no calib) are divided train 75 % / calib 25 %.
    3. Everything else: failure episodes go to test; nominal ones are divided train 60 % /
       calib 20 % / test 20 %.

    Divisions rank episodes by the sha256 of their id, so they are deterministic, independent of
    the reading order and need no seed. Dataset order is kept inside each split.
    """
    out: dict[str, list[Pending]] = {s: [] for s in SPLITS}
    pool: list[Pending] = []
    free: list[Pending] = []
    for p in items:
        if p.split is not None:
            out[p.split].append(p)
        elif p.pool == "train":
            pool.append(p)
        elif p.is_failure:
            out["test"].append(p)
        else:
            free.append(p)
    parts: list[dict[str, list[Pending]]] = []
    if pool:
        parts.append(_carve(pool, (1 - CALIB_FRACTION, CALIB_FRACTION), ("train", "calib")))
    if free:
        parts.append(_carve(free, NOMINAL_FRACTIONS, SPLITS))
    for part in parts:
        for s, ps in part.items():
            out[s].extend(ps)
    order = {id(p): i for i, p in enumerate(items)}
    return {s: sorted(ps, key=lambda p: order[id(p)]) for s, ps in out.items()}


def episodes_to_pending(episodes: Iterable[Episode], split: str | None = None) -> list[Pending]:
    def const(ep: Episode) -> Callable[[], Episode]:
        return lambda: ep

    return [Pending(ep.episode_id, ep.is_failure, const(ep), split=split) for ep in episodes]


def normalise_splits(
    episodes: Mapping[str, Sequence[Episode]] | Sequence[Episode], where: object
) -> dict[str, list[Episode]]:
    """``{split: episodes}`` with canonical split names; a plain sequence goes through the policy."""
    if isinstance(episodes, Mapping):
        out: dict[str, list[Episode]] = {s: [] for s in SPLITS}
        for name, eps in episodes.items():
            out[check_split(name, where)].extend(eps)
    else:
        resolved = resolve_splits(episodes_to_pending(episodes))
        out = {s: [p.build() for p in ps] for s, ps in resolved.items()}
    ids = [ep.episode_id for eps in out.values() for ep in eps]
    dup = sorted(i for i, n in collections.Counter(ids).items() if n > 1)
    if dup:
        raise DatasetError(f"{where}: duplicate episode ids {dup[:3]}; ids must be unique")
    if not ids:
        raise DatasetError(f"{where}: no episodes to write")
    return out


# ----------------------------------------------------------------------------- labels
def labels_from_steps(raw: np.ndarray, where: str) -> tuple[np.ndarray, int | None, int]:
    """Step labels -> (labels, onset_step, n_changed).

    The pipeline's labels are 1 from the onset on (a failure persists). A source whose labels
    return to 0 after the first 1 is normalised to that convention; ``n_changed`` counts the steps
    that changed.

    Args:
        raw: (T,) values that must be 0/1 (bool, int or float).
        where: Names the source in errors.
    """
    a = np.asarray(raw)
    if a.dtype == np.bool_:
        a = a.astype(np.int8)
    if a.ndim != 1:
        raise DatasetError(f"{where}: labels must be one value per step, got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.number):
        raise DatasetError(f"{where}: labels must be numeric 0/1, got dtype {a.dtype}")
    if not np.isin(a, (0, 1)).all():
        bad = int(np.argmax(~np.isin(a, (0, 1))))
        raise DatasetError(f"{where}: label at step {bad} is {a[bad]!r}, expected 0 or 1")
    T = a.shape[0]
    if not a.any():
        return np.zeros(T, np.int8), None, 0
    onset = int(np.argmax(a != 0))
    labels = (np.arange(T) >= onset).astype(np.int8)
    return labels, onset, int((labels != a.astype(np.int8)).sum())


def onset_labels(T: int, onset: int | None) -> np.ndarray:
    labels = np.zeros(T, np.int8)
    if onset is not None:
        labels[onset:] = 1
    return labels


def failure_name(name: object, default: str) -> str:
    if isinstance(name, str) and name and name != NOMINAL:
        return name
    return default


# ----------------------------------------------------------------------------- output
def json_default(o: Any) -> Any:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")
