import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.metrics import average_precision_score, matthews_corrcoef

from watchdog.metrics import (
    average_precision,
    binary_metrics,
    episode_metrics,
    evaluate_scores,
    max_mcc,
)
from watchdog.synthetic import toy_dataset


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 10_000), st.integers(5, 200), st.sampled_from([0, 1, 2]))
def test_against_sklearn(seed, n, decimals):
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 2, n)
    if y.sum() in (0, n):
        y[0] = 1 - y[0]
    s = np.round(rng.normal(size=n) + y, decimals)  # ties included
    assert average_precision(y, s) == pytest.approx(average_precision_score(y, s), abs=1e-12)
    brute = max(max(matthews_corrcoef(y, s >= t) for t in np.unique(s)), 0.0)
    assert max_mcc(y, s) == pytest.approx(brute, abs=1e-12)
    d = s > np.median(s)
    assert binary_metrics(y, d)["mcc"] == pytest.approx(matthews_corrcoef(y, d), abs=1e-12)


def test_binary_rates():
    m = binary_metrics(np.array([1, 1, 0, 0, 0]), np.array([1, 0, 1, 0, 0]))
    assert m["tpr"] == 0.5 and m["tnr"] == pytest.approx(2 / 3)


def test_episode_metrics_counts_early_alarm_as_false():
    m = episode_metrics([None, None, 10, 10, 10], [None, 3, 12, 5, None], [10.0] * 5)
    assert m["false_alarm_rate"] == 0.5
    assert m["detection_rate"] == pytest.approx(1 / 3)
    assert m["median_delay_s"] == pytest.approx(0.2)


def test_per_failure_breakdown_uses_all_negatives():
    nom, fail = toy_dataset(4, 3, seed=2)
    eps = nom + fail
    scores = [ep.labels.astype(float) + 0.01 * np.arange(ep.T) / ep.T for ep in eps]  # perfect
    r = evaluate_scores(eps, scores, threshold=0.5)
    assert r["step"]["aupr"] == pytest.approx(1.0) and r["step"]["max_mcc"] == pytest.approx(1.0)
    assert r["episode"]["detection_rate"] == 1.0 and r["episode"]["false_alarm_rate"] == 0.0
    mode = r["per_failure"]["misplacement"]
    assert mode["episode"]["n_nominal"] == 4 and mode["episode"]["n_failure"] == 3
