"""Episode bootstrap of the suite metrics: percentile intervals and paired differences.

What is resampled: the **test episodes** of one task, with replacement, *within each test mode*
(stratified: nominal, each benign variation, each failure mode keeps its episode count, as the
generator fixes it; so every failure group always has positives and every rate its
denominator). The fitted model and the conformal threshold are held fixed: an interval covers
the sampling of test episodes, conditional on the training and calibration splits.

A resample is a vector of counts ``c`` (how often each episode was drawn). A metric of the
resample is the metric of the data set in which episode ``i`` appears ``c_i`` times; for the
step metrics this is computed exactly without materialising it, by weighting each step of
episode ``i`` by ``c_i`` over one fixed sort of the scores (duplicated steps tie, and tied
scores form one threshold, so the weighted cumulative counts equal the duplicated ones;
``tests/test_suite.py`` checks this against :func:`watchdog.evaluation.metrics.average_precision` on
materialised resamples).

The counts depend only on ``(seed, task, the strata)``, so two runs, or two detectors, scored on
the same episodes see the same resamples: a **paired** bootstrap of ``metric(new) −
metric(old)``. Intervals are percentile intervals at ``level`` (default 95 %) from ``B``
resamples (default 1000, seed 0; both fixed by the suite).

Groups, as in :func:`watchdog.evaluation.metrics.evaluate_scores`: ``overall`` (every test episode),
``failure:<mode>`` (that mode's episodes and every episode without failure), and
``benign:<variation>`` (the episodes under that variation; ``benign:none`` the plain nominal
ones), where only the false-alarm rate is defined.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from watchdog.core.errors import ConfigError

#: The metrics that carry intervals, and whether higher is better.
METRICS: dict[str, bool] = {
    "aupr": True,
    "max_mcc": True,
    "detection_rate": True,
    "false_alarm_rate": False,
}
LABELS = {
    "aupr": "AUPR",
    "max_mcc": "max-MCC",
    "detection_rate": "detection rate",
    "false_alarm_rate": "false-alarm rate",
}
_CHUNK = 128  # resamples per vectorised block: (chunk, steps) float64 arrays stay small


@dataclasses.dataclass(frozen=True)
class BootstrapSpec:
    """Resamples ``B``, ``seed`` and interval ``level`` of a suite's bootstrap."""

    B: int = 1000
    seed: int = 0
    level: float = 0.95

    def checked(self, where: str) -> BootstrapSpec:
        if isinstance(self.B, bool) or not isinstance(self.B, int) or self.B < 10:
            raise ConfigError(f"{where}: bootstrap 'B' must be an integer >= 10, got {self.B!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"{where}: bootstrap 'seed' must be an integer >= 0")
        if not 0 < float(self.level) < 1:
            raise ConfigError(f"{where}: bootstrap 'level' must be in (0, 1), got {self.level}")
        return self

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self) | {
            "method": "percentile",
            "resampled": "test episodes, with replacement, within each test mode",
        }


@dataclasses.dataclass(frozen=True)
class EpisodeTable:
    """Per-episode facts of one task's test split, all a metric needs besides the scores.

    Attributes:
        modes: (E,) test mode of each episode (the bootstrap strata).
        failures: (E,) failure mode, ``"nominal"`` for an episode without failure.
        benign: (E,) benign variations of each episode.
        onsets: (E,) int, failure onset step, -1 for none.
        offsets: (E + 1,) int, episode ``i`` owns steps ``offsets[i]:offsets[i + 1]``.
        labels: (N,) bool, per-step failure labels, episodes concatenated.
    """

    modes: tuple[str, ...]
    failures: tuple[str, ...]
    benign: tuple[tuple[str, ...], ...]
    onsets: np.ndarray
    offsets: np.ndarray
    labels: np.ndarray

    @property
    def n(self) -> int:
        return len(self.modes)

    def groups(self) -> dict[str, np.ndarray]:
        """Episode indices of each group (module docstring), in a fixed order."""
        idx = np.arange(self.n)
        neg = idx[self.onsets < 0]
        out = {"overall": idx}
        for m in sorted({self.failures[i] for i in idx[self.onsets >= 0]}):
            pos = [i for i in idx if self.onsets[i] >= 0 and self.failures[i] == m]
            out[f"failure:{m}"] = np.sort(np.r_[pos, neg].astype(np.int64))
        variations = sorted({b for i in neg for b in self.benign[i]})
        for b in variations:
            out[f"benign:{b}"] = np.array([i for i in neg if b in self.benign[i]], np.int64)
        plain = np.array([i for i in neg if not self.benign[i]], np.int64)
        if variations and plain.size:
            out["benign:none"] = plain
        return out


def resample_counts(strata: Sequence[str], spec: BootstrapSpec, salt: str) -> np.ndarray:
    """(B, E) int counts of each episode in each resample, stratified by ``strata``.

    Depends only on ``spec.seed``, ``salt`` (the task) and ``strata``: runs on the same episodes
    share their resamples, which makes comparisons paired.
    """
    strata = list(strata)
    rng = np.random.default_rng([spec.seed, zlib.crc32(salt.encode())])
    counts = np.zeros((spec.B, len(strata)), np.int64)
    for s in sorted(set(strata)):
        members = np.array([i for i, x in enumerate(strata) if x == s])
        draws = rng.integers(0, members.size, size=(spec.B, members.size))
        for j in range(members.size):  # count how often member j was drawn in each resample
            counts[:, members[j]] = (draws == j).sum(axis=1)
    return counts


def _step_arrays(table: EpisodeTable, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step positions of the group's episodes and the episode of each step."""
    spans = [np.arange(table.offsets[i], table.offsets[i + 1]) for i in idx]
    steps = np.concatenate(spans) if spans else np.zeros(0, np.int64)
    owner = np.concatenate([np.full(s.size, i, np.int64) for i, s in zip(idx, spans, strict=True)])
    return steps, owner


def _weighted_step_metrics(
    y: np.ndarray, s: np.ndarray, owner: np.ndarray, counts: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """AUPR and max-MCC of each resample (rows of ``counts``), exact (module docstring).

    Shapes:
        y, s, owner: (N,) labels, scores, episode of each step.
        counts: (R, E) episode counts.
        returns: two (R,) arrays.
    """
    order = np.argsort(-s, kind="mergesort")
    ys, ss, own = y[order].astype(np.float64), s[order], owner[order]
    last = np.r_[np.nonzero(np.diff(ss))[0], ss.size - 1]  # last index of each distinct score
    aps, mccs = [], []
    for lo in range(0, counts.shape[0], _CHUNK):
        w = counts[lo : lo + _CHUNK][:, own].astype(np.float64)  # (r, N)
        tp = np.cumsum(w * ys, axis=1)[:, last]
        fp = np.cumsum(w * (1.0 - ys), axis=1)[:, last]
        P, N = tp[:, -1:], fp[:, -1:]
        with np.errstate(invalid="ignore", divide="ignore"):
            prec = np.where(tp + fp > 0, tp / np.where(tp + fp > 0, tp + fp, 1.0), 0.0)
            rec = tp / P
            ap = np.sum(np.diff(rec, axis=1, prepend=0.0) * prec, axis=1)
        aps.append(np.where(P[:, 0] > 0, ap, np.nan))
        fn, tn = P - tp, N - fp
        num = tp * tn - fp * fn
        den = np.sqrt((tp + fp) * (tp + fn) * (tn + fp) * (tn + fn))
        mcc = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
        ok = (P[:, 0] > 0) & (N[:, 0] > 0)
        mccs.append(np.where(ok, np.maximum(0.0, mcc.max(axis=1)), 0.0))
    return np.concatenate(aps), np.concatenate(mccs)


def _episode_flags(table: EpisodeTable, first_alarm: np.ndarray) -> dict[str, np.ndarray]:
    """Per-episode outcome indicators of :mod:`watchdog.evaluation.metrics` (first alarm -1: none)."""
    on, fa = table.onsets, np.asarray(first_alarm)
    failure = on >= 0
    early = failure & (fa >= 0) & (fa < on)
    return {
        "failure": failure,
        "detected": failure & (fa >= on) & (fa >= 0),
        "false_alarm": (~failure & (fa >= 0)) | early,
        "chance": ~failure | (on > 0),  # onset 0: no step could raise a false alarm
    }


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1), np.nan)


def metric_reps(
    table: EpisodeTable,
    scores: np.ndarray,
    first_alarm: np.ndarray,
    counts: np.ndarray,
    groups: Mapping[str, np.ndarray] | None = None,
) -> dict[str, dict[str, np.ndarray]]:
    """Every metric of every group under each resample.

    Args:
        table: The task's episodes.
        scores: (N,) step scores, episodes concatenated as ``table.offsets``.
        first_alarm: (E,) first alarming step per episode, -1 when it never alarms.
        counts: (R, E) episode counts; ``np.ones((1, E))`` gives the point estimates.
        groups: Episode indices per group (default ``table.groups()``).

    Returns:
        ``{group: {metric: (R,) values}}`` (NaN where undefined).
    """
    counts = np.asarray(counts)
    flags = _episode_flags(table, first_alarm)
    out: dict[str, dict[str, np.ndarray]] = {}
    for g, idx in (groups or table.groups()).items():
        c = np.zeros_like(counts)
        c[:, idx] = counts[:, idx]  # episodes outside the group weigh nothing

        def total(flag: str, c: np.ndarray = c) -> np.ndarray:
            return (c * flags[flag]).sum(axis=1)

        block = {
            "detection_rate": _ratio(total("detected"), total("failure")),
            "false_alarm_rate": _ratio(total("false_alarm"), total("chance")),
        }
        if flags["failure"][idx].any():
            steps, owner = _step_arrays(table, idx)
            ap, mcc = _weighted_step_metrics(table.labels[steps], scores[steps], owner, counts)
            block |= {"aupr": ap, "max_mcc": mcc}
        else:
            block |= {"aupr": np.full(counts.shape[0], np.nan)} | {
                "max_mcc": np.full(counts.shape[0], np.nan)
            }
        out[g] = {m: block[m] for m in METRICS}
    return out


def percentile_interval(reps: np.ndarray, level: float) -> tuple[float, float] | None:
    """The percentile interval of the finite replicates; None when there are none."""
    r = np.asarray(reps, dtype=np.float64)
    r = r[np.isfinite(r)]
    if r.size == 0:
        return None
    a = (1.0 - level) / 2.0
    lo, hi = np.percentile(r, [100 * a, 100 * (1 - a)])
    return float(lo), float(hi)


def summarise(
    point: Mapping[str, Mapping[str, np.ndarray]],
    reps: Mapping[str, Mapping[str, np.ndarray]],
    level: float,
) -> dict[str, dict[str, dict[str, float | None]]]:
    """``{group: {metric: {"value", "lo", "hi"}}}`` from point estimates and replicates."""
    out: dict[str, dict[str, dict[str, float | None]]] = {}
    for g, block in point.items():
        out[g] = {}
        for m, v in block.items():
            value = float(v[0])
            ci = percentile_interval(reps[g][m], level) if np.isfinite(value) else None
            out[g][m] = {
                "value": value if np.isfinite(value) else None,
                "lo": None if ci is None else ci[0],
                "hi": None if ci is None else ci[1],
            }
    return out
