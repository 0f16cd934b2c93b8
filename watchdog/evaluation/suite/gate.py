"""Paired comparisons and the regression gate.

A comparison of ``new`` against ``old`` (two runs of one detector, or two detectors of one run)
recomputes every metric of both from the stored per-episode scores under the *same* episode
resamples (:func:`~watchdog.evaluation.suite.bootstrap.resample_counts`) and takes the percentile
interval of the paired change ``metric(new) − metric(old)``.

The gate: a detector **regressed** on a metric of a group (a task's ``overall``, any failure
mode or benign variation) when its paired interval lies entirely on the worse side of zero
(below for AUPR, max-MCC and detection rate; above for the false-alarm rate) and the change
exceeds the suite's ``min_effect`` (default 0; a floor against platform-level float noise).
A deterministic rerun has a change of exactly zero everywhere and passes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from watchdog.core.errors import ConfigError, DatasetError
from watchdog.evaluation.suite.bootstrap import (
    LABELS,
    METRICS,
    BootstrapSpec,
    EpisodeTable,
    metric_reps,
    percentile_interval,
)
from watchdog.evaluation.suite.bootstrap import resample_counts as _counts
from watchdog.evaluation.suite.results import SuiteRun


@dataclasses.dataclass(frozen=True)
class Comparison:
    """One paired comparison of a metric on one group (old and new are point estimates)."""

    detector: str
    task: str
    group: str
    metric: str
    old: float
    new: float
    lo: float
    hi: float
    level: float
    B: int
    seed: int
    regressed: bool
    improved: bool

    @property
    def change(self) -> float:
        return self.new - self.old

    def message(self) -> str:
        """One line naming the detector, the metric, old and new values and the interval."""
        return (
            f"{self.detector} on {self.task} {self.group}: {LABELS[self.metric]} "
            f"{self.old:.3f} -> {self.new:.3f} (change {self.change:+.3f}, paired "
            f"{self.level:.0%} interval [{self.lo:+.3f}, {self.hi:+.3f}], B={self.B}, "
            f"seed {self.seed})"
        )


#: A regression is a comparison whose ``regressed`` is true.
Regression = Comparison


def bootstrap_spec(run: SuiteRun) -> BootstrapSpec:
    """The (B, seed, level) a run was summarised with."""
    b = run.results["bootstrap"]
    return BootstrapSpec(B=int(b["B"]), seed=int(b["seed"]), level=float(b["level"]))


def _min_effect(run: SuiteRun) -> float:
    gate = run.results.get("definition", {}).get("gate", {})
    return float(gate.get("min_effect", 0.0)) if isinstance(gate, dict) else 0.0


def _same_episodes(old: SuiteRun, new: SuiteRun, task: str) -> None:
    a = [(r["episode_id"], r["sha256"]) for r in old.rows(task)]
    b = [(r["episode_id"], r["sha256"]) for r in new.rows(task)]
    if a == b:
        return
    first = next(
        (x[0] for x, y in zip(a, b, strict=False) if x != y), (a if len(a) > len(b) else b)[-1][0]
    )
    raise DatasetError(
        f"{old.path}: {task} test episodes differ from this run's (first: {first!r}); a "
        "paired comparison needs the same episodes: run the same suite"
    )


Reps = dict[str, dict[str, np.ndarray]]


def _reps(
    run: SuiteRun, task: str, det: str, spec: BootstrapSpec, table: EpisodeTable
) -> tuple[Reps, Reps]:
    """(point estimates, replicates) of one detector, memoised on the run.

    ``table`` is the comparison's episode table: the resamples are drawn from its strata, so
    both sides of a pair see the same ones (their episodes were checked equal)."""
    key = ("reps", task, det, spec)
    if key not in run.cache:
        s, fa = run.scores(task, det), run.first_alarm(task, det)
        ones = np.ones((1, table.n), np.int64)
        counts = _counts(table.modes, spec, task)
        run.cache[key] = (metric_reps(table, s, fa, ones), metric_reps(table, s, fa, counts))
    return run.cache[key]


def paired_deltas(
    run_a: SuiteRun,
    det_a: str,
    run_b: SuiteRun,
    det_b: str,
    task: str,
    spec: BootstrapSpec,
) -> dict[str, dict[str, tuple[float, float, float, float]]]:
    """``{group: {metric: (value_a, value_b, lo, hi)}}``: the paired interval of b − a."""
    table = run_b.table(task)
    groups = table.groups()
    pa, ra = _reps(run_a, task, det_a, spec, table)
    pb, rb = _reps(run_b, task, det_b, spec, table)
    out: dict[str, dict[str, tuple[float, float, float, float]]] = {}
    for g in groups:
        for m in METRICS:
            va, vb = float(pa[g][m][0]), float(pb[g][m][0])
            ci = percentile_interval(rb[g][m] - ra[g][m], spec.level)
            if ci is None or not (np.isfinite(va) and np.isfinite(vb)):
                continue
            out.setdefault(g, {})[m] = (va, vb, ci[0], ci[1])
    return out


def compare_runs(
    old: SuiteRun,
    new: SuiteRun,
    detectors: Sequence[str] | None = None,
    min_effect: float | None = None,
) -> list[Comparison]:
    """Every paired comparison of the detectors both runs hold, on every task and group.

    The bootstrap (B, seed, level) is the new run's; both runs are resampled identically.

    Raises:
        DatasetError: A task's test episodes differ between the runs.
        ConfigError: No detector in common.
    """
    spec = bootstrap_spec(new)
    eff = _min_effect(new) if min_effect is None else float(min_effect)
    out: list[Comparison] = []
    common_any = False
    for task in new.tasks:
        if task not in old.tasks:
            continue
        _same_episodes(old, new, task)
        names = [d for d in new.detectors(task) if d in old.detectors(task)]
        if detectors is not None:
            names = [d for d in names if d in detectors]
        common_any |= bool(names)
        for det in names:
            for g, block in paired_deltas(old, det, new, det, task, spec).items():
                for m, (vo, vn, lo, hi) in block.items():
                    higher = METRICS[m]
                    worse = (hi < 0) if higher else (lo > 0)
                    better = (lo > 0) if higher else (hi < 0)
                    big = abs(vn - vo) > eff
                    out.append(
                        Comparison(
                            det,
                            task,
                            g,
                            m,
                            vo,
                            vn,
                            lo,
                            hi,
                            spec.level,
                            spec.B,
                            spec.seed,
                            regressed=worse and big,
                            improved=better and big,
                        )
                    )
    if not common_any:
        raise ConfigError(
            f"{old.path}: no detector in common with this run (baseline: "
            f"{', '.join(old.results.get('detectors', []))}; run: "
            f"{', '.join(new.results.get('detectors', []))})"
        )
    return out


def gate(
    old: SuiteRun,
    new: SuiteRun,
    detectors: Sequence[str] | None = None,
    min_effect: float | None = None,
) -> list[Comparison]:
    """The regressions of ``new`` against the baseline ``old`` (empty: the gate passes)."""
    return [c for c in compare_runs(old, new, detectors, min_effect) if c.regressed]
