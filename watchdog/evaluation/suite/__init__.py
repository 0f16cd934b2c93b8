"""Versioned benchmark suites: pinned data, bootstrap intervals, a regression gate, a leaderboard.

A *suite* (:mod:`watchdog.evaluation.suite.definition`) is a committed JSON file that fixes, per task and
embodiment, the dataset seed, the split sizes, the failure modes and benign variations, α, the
calibration band and the detectors. Beside it, ``NAME.digests.json`` pins the sha256 of every
episode of every split the suite generates; :func:`run_suite` regenerates the data, checks
every digest and refuses to score data that differs (:class:`DigestMismatchError`).

Every AUPR, max-MCC, detection rate and false-alarm rate of a run carries a 95 % percentile
bootstrap interval over test episodes (:mod:`watchdog.evaluation.suite.bootstrap`), and every comparison
(two detectors, or two runs of one detector) is a paired bootstrap over the same episodes
(:mod:`watchdog.evaluation.suite.gate`). ``watchdog suite report`` renders the leaderboard
(:mod:`watchdog.evaluation.suite.leaderboard`). The results format is described in
:mod:`watchdog.evaluation.suite.results`.
"""

from __future__ import annotations

from watchdog.evaluation.suite.bootstrap import BootstrapSpec, metric_reps, resample_counts
from watchdog.evaluation.suite.definition import (
    DigestMismatchError,
    Suite,
    list_suites,
    load_suite,
)
from watchdog.evaluation.suite.gate import Regression, compare_runs, gate
from watchdog.evaluation.suite.results import load_results
from watchdog.evaluation.suite.run import run_suite, write_digests

__all__ = [
    "BootstrapSpec",
    "DigestMismatchError",
    "Regression",
    "Suite",
    "compare_runs",
    "gate",
    "list_suites",
    "load_results",
    "load_suite",
    "metric_reps",
    "resample_counts",
    "run_suite",
    "write_digests",
]
