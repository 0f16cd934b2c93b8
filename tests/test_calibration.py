import math
import warnings

import numpy as np
import pytest
from scipy.stats import binom

from watchdog.calibration import ConformalCalibrator, min_calibration_size
from watchdog.errors import ConfigError, NotFittedError


def test_rank_and_threshold_exact():
    scores = [np.array([0.0, float(v)]) for v in range(1, 21)]  # maxima 1..20
    c = ConformalCalibrator(0.1).fit(scores)
    assert c.rank_ == math.ceil(21 * 0.9) == 19
    assert c.threshold_ == 19.0
    assert c.decide(np.array([18.0, 19.0, 19.5])).tolist() == [False, False, True]  # strict >
    assert c.first_alarm(np.array([1.0, 20.0, 30.0])) == 1
    assert c.first_alarm(np.array([1.0])) is None


def test_too_few_episodes_gives_inf_and_warns():
    with pytest.warns(UserWarning, match=r"needs at least 19 calibration episodes, got 10"):
        c = ConformalCalibrator(0.05).fit([np.array([v]) for v in range(10)])
    assert math.isinf(c.threshold_) and not c.decide(np.array([1e300])).any()
    assert min_calibration_size(0.05) == 19 and min_calibration_size(0.1) == 9
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ConformalCalibrator(0.05).fit([np.array([v]) for v in range(19)])


def test_errors():
    with pytest.raises(NotFittedError):
        ConformalCalibrator().decide(np.zeros(3))
    with pytest.raises(ConfigError, match="alpha"):
        ConformalCalibrator(1.5).fit([np.zeros(2)])
    with pytest.raises(ConfigError, match="non-finite"):
        ConformalCalibrator().fit([np.array([np.nan])])


def test_round_trip():
    c = ConformalCalibrator(0.2).fit([np.arange(k + 1.0) for k in range(12)])
    d = ConformalCalibrator.from_dict(c.to_dict())
    assert d.threshold_ == c.threshold_ and d.n_ == c.n_


@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.2])
def test_false_alarm_rate_over_random_splits(alpha):
    """MAPIE-style: over many random calibration/test splits of nominal score traces, the
    episode-level false-alarm rate is at most alpha within binomial tolerance."""
    rng = np.random.default_rng(1234)
    n_cal, n_test, n_rep = 40, 200, 200
    false_alarms = 0
    for _ in range(n_rep):
        # Nominal traces of varying length, a random walk of scores (exchangeable episodes).
        traces = [np.cumsum(rng.normal(size=rng.integers(20, 60))) for _ in range(n_cal + n_test)]
        idx = rng.permutation(len(traces))
        cal = ConformalCalibrator(alpha).fit([traces[i] for i in idx[:n_cal]])
        false_alarms += sum(cal.first_alarm(traces[i]) is not None for i in idx[n_cal:])
    total = n_rep * n_test
    rate = false_alarms / total
    # Upper tolerance: the alpha-level rate plus a 99.9 % binomial margin.
    upper = binom.ppf(0.999, total, alpha) / total
    assert rate <= upper, (rate, upper)
    # And it is not trivially conservative: the expected rate is about alpha * (1 - 1/(n+1)).
    assert rate >= alpha - 0.05
