"""Assertions for a user's own test suite: the regression gate of ``watchdog suite`` in pytest.

A user registers a detector through the ``watchdog.detectors`` entry point (see
:data:`watchdog.detectors.registry.ENTRY_POINT_GROUP`), commits one suite run as a baseline, and tests::

    from watchdog.testing.asserts import assert_detector_not_worse

    def test_my_detector_did_not_regress(tmp_path):
        assert_detector_not_worse("my-det", "tests/baselines/v1-ci", tmp_path, suite="v1-ci")

:func:`assert_detector_not_worse` runs the suite for that detector and fails (an
``AssertionError`` with one line per regression, the same lines as ``watchdog suite run
--baseline``) when it got worse beyond its paired bootstrap interval on any task, failure mode
or benign variation. :func:`assert_no_regression` gates two existing runs, and
:func:`assert_not_worse_than` compares two detectors of one run (paired, same episodes).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from failure_injectors.generate import generate_dataset
from watchdog.detectors.base import BaseDetector
from watchdog.evaluation.suite.bootstrap import LABELS, METRICS
from watchdog.evaluation.suite.definition import Suite, load_suite
from watchdog.evaluation.suite.gate import bootstrap_spec, gate, paired_deltas
from watchdog.evaluation.suite.results import SuiteRun, load_results
from watchdog.evaluation.suite.run import run_suite

__all__ = ["assert_detector_not_worse", "assert_no_regression", "assert_not_worse_than"]

RunLike = SuiteRun | str | os.PathLike[str]


def _run(r: RunLike) -> SuiteRun:
    return r if isinstance(r, SuiteRun) else load_results(r)


def assert_no_regression(
    new: RunLike,
    baseline: RunLike,
    *,
    detectors: Sequence[str] | None = None,
    min_effect: float | None = None,
) -> None:
    """Fail when a detector of ``new`` got worse than in ``baseline`` (the suite's gate).

    Raises:
        AssertionError: One line per regression (detector, metric, old, new, interval).
    """
    bad = gate(_run(baseline), _run(new), detectors, min_effect)
    if bad:
        raise AssertionError("\n".join(f"regression: {c.message()}" for c in bad))


def assert_detector_not_worse(
    detector: str | BaseDetector,
    baseline: RunLike,
    out: str | os.PathLike[str],
    *,
    suite: str | Suite = "v1-ci",
    label: str | None = None,
    min_effect: float | None = None,
) -> SuiteRun:
    """Run ``suite`` for one detector into ``out`` and gate it against ``baseline``.

    Args:
        detector: A registered spec (``name[:preset]``, entry points included) or an unfitted
            detector instance (then ``label`` names its row in the baseline).
        baseline: An earlier run (directory or results.json) holding that detector's row.
        out: Output directory of the new run.
        suite: Suite name or loaded suite; must be the baseline's (same episodes).
        label: Row name for an instance (default: its ``name``).
        min_effect: Overrides the suite's ``gate.min_effect``.

    Returns:
        The new run.
    """
    s = suite if isinstance(suite, Suite) else load_suite(suite)
    if isinstance(detector, BaseDetector):
        spec: str | tuple[str, BaseDetector] = (label or detector.name, detector)
        name = spec[0]
    else:
        spec = name = detector
    run_suite(s, out, [spec], generate=generate_dataset)
    new = load_results(Path(out))
    assert_no_regression(new, baseline, detectors=[name], min_effect=min_effect)
    return new


def assert_not_worse_than(
    run: RunLike,
    detector: str,
    reference: str,
    metrics: Sequence[str] = ("aupr",),
    group: str = "overall",
) -> None:
    """Fail when ``detector`` is worse than ``reference`` in one run beyond the paired interval.

    Raises:
        AssertionError: One line per task and metric where the paired 95 % interval of
            (detector − reference) lies on the worse side of zero.
    """
    r = _run(run)
    spec = bootstrap_spec(r)
    lines = []
    for task in r.tasks:
        got = paired_deltas(r, reference, r, detector, task, spec).get(group, {})
        for m in metrics:
            if m not in got:
                continue
            ref, det, lo, hi = got[m]
            if (hi < 0) if METRICS[m] else (lo > 0):
                lines.append(
                    f"{detector} is worse than {reference} on {task} {group}: {LABELS[m]} "
                    f"{det:.3f} vs {ref:.3f} (paired {spec.level:.0%} interval of the "
                    f"difference [{lo:+.3f}, {hi:+.3f}], B={spec.B}, seed {spec.seed})"
                )
    if lines:
        raise AssertionError("\n".join(lines))
