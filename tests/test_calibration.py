import json
import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.stats import binom

from watchdog.calibration.conformal import (
    ConformalCalibrator,
    calibration_peaks,
    kth_largest_windows,
    min_calibration_size,
    step_phases,
)
from watchdog.core.errors import ConfigError, DatasetError, NotFittedError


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


# =============================================================================== bands
# Synthetic nominal score traces with time-varying structure: a warm-up spike at the first
# steps and a "grasp" bump around step 40 (±2 steps), on unit noise; lengths vary.
def nominal_traces(rng, n):
    out = []
    for _ in range(n):
        T = int(rng.integers(60, 100))
        s = rng.normal(size=T)
        s[:3] += rng.uniform(5.0, 8.0)  # warm-up spike
        g = 40 + int(rng.integers(-2, 3))
        s[g : g + 4] += rng.uniform(3.0, 5.0)  # grasp bump
        out.append(s)
    return out


CONFIGS = [
    dict(band="max", persist=1),
    dict(band="max", persist=3),
    dict(band="progress", persist=1),
    dict(band="progress", persist=3),
    dict(band="progress", persist=2, persist_window=4),
]


def _fit(cfg, rng, alpha=0.1, n_cal=40, n_ref=30, cal=None):
    cal_traces = nominal_traces(rng, n_cal) if cal is None else cal
    ref = nominal_traces(rng, n_ref)
    return ConformalCalibrator(alpha, **cfg).fit(cal_traces, reference_scores=ref)


def _tolerance(alpha, n_cal, n_rep, n_test):
    """4 sd of the mean FAR over repetitions: calibration (beta) plus test (binomial) noise."""
    k = math.ceil((n_cal + 1) * (1 - alpha))
    a, b = n_cal + 1 - k, k
    var_beta = a * b / ((a + b) ** 2 * (a + b + 1))
    return 4 * math.sqrt(var_beta / n_rep + alpha * (1 - alpha) / (n_rep * n_test))


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: "-".join(f"{v}" for v in c.values()))
def test_band_false_alarm_rate_over_random_splits(cfg):
    """MAPIE-style: each repetition draws reference, calibration and test nominal episodes; the
    mean episode FAR is <= alpha and >= alpha - 1/(n+1) (continuous scores), within tolerance.
    """
    alpha, n_cal, n_test, n_rep = 0.1, 40, 100, 150
    rng = np.random.default_rng(99)
    alarms = 0
    for _ in range(n_rep):
        cal = _fit(cfg, rng, alpha, n_cal)
        alarms += sum(cal.first_alarm(s) is not None for s in nominal_traces(rng, n_test))
    rate = alarms / (n_rep * n_test)
    tol = _tolerance(alpha, n_cal, n_rep, n_test)
    assert rate <= alpha + tol, (rate, alpha + tol)
    assert rate >= alpha - 1 / (n_cal + 1) - tol, (rate, alpha - 1 / (n_cal + 1) - tol)


def test_progress_band_catches_a_late_failure_max_misses():
    """A failure bump of +5.5 for 5 steps at step 52, where nominal scores are quiet: the flat
    threshold sits above the warm-up spike and misses it; the progress band does not."""
    rng = np.random.default_rng(5)
    flat = _fit(dict(band="max"), rng)
    prog = _fit(dict(band="progress"), rng)
    failures = nominal_traces(rng, 50)
    for s in failures:
        s[52:57] += 5.5
    caught_flat = np.mean([flat.first_alarm(s) is not None for s in failures])
    caught_prog = np.mean([prog.first_alarm(s) is not None for s in failures])
    late = [prog.first_alarm(s) for s in failures if prog.first_alarm(s) is not None]
    assert caught_flat < 0.2 and caught_prog > 0.8, (caught_flat, caught_prog)
    assert np.median(late) >= 52  # caught at the failure, not before


def test_persistence_catches_a_sustained_shift_single_spikes_hide():
    """Nominal traces carry one random-time spike of +6; a sustained +3.5 shift over 15 steps
    stays below the flat maximum but above the 3-step persistent one."""

    def spiky(rng, n):
        out = []
        for _ in range(n):
            s = rng.normal(size=80)
            s[rng.integers(0, 80)] += 6.0
            out.append(s)
        return out

    rng = np.random.default_rng(6)
    one = ConformalCalibrator(0.1).fit(spiky(rng, 40))
    three = ConformalCalibrator(0.1, persist=3).fit(spiky(rng, 40))
    failures = spiky(rng, 50)
    for s in failures:
        s[50:65] += 3.5
    rate1 = np.mean([one.first_alarm(s) is not None for s in failures])
    rate3 = np.mean([three.first_alarm(s) is not None for s in failures])
    assert rate3 > 0.8 and rate1 < rate3 - 0.3, (rate1, rate3)


def test_persistence_statistic_is_kth_largest_of_window():
    c = ConformalCalibrator(0.2, persist=2, persist_window=3).fit([np.arange(5.0)] * 9)
    s = np.array([5.0, 1.0, 4.0, 2.0, 0.0, 3.0])
    w = c.statistic(s)
    # t=0: one step only -> floor; then 2nd largest of the last <= 3 steps
    assert w[0] == c.floor_ == 0.0
    assert w[1:].tolist() == [1.0, 4.0, 2.0, 2.0, 2.0]
    # k consecutive: W = min of the last k
    c3 = ConformalCalibrator(0.2, persist=3).fit([np.arange(5.0)] * 9)
    assert c3.statistic(s)[2:].tolist() == [1.0, 1.0, 0.0, 0.0]
    assert c3.threshold_ == 2.0  # max over t of min(s[t-2:t+1]) of arange(5) is 2
    assert c3.decide(np.array([9.0, 9.0, 1.0, 2.5, 2.5, 2.5])).tolist() == [False] * 5 + [True]


def test_early_steps_cannot_alarm_and_short_calibration_traces_refused():
    c = ConformalCalibrator(0.2, persist=3).fit([np.zeros(10)] * 9)
    assert c.first_alarm(np.array([1e9, 1e9, 0.0])) is None  # never 3 steps above
    assert c.first_alarm(np.array([1e9, 1e9, 1e9])) == 2
    with pytest.raises(ConfigError, match="fewer than persist=3"):
        ConformalCalibrator(0.2, persist=3).fit([np.zeros(10), np.zeros(2)])


def test_progress_band_location_scale_floor_and_hold():
    rng = np.random.default_rng(0)
    # reference: exactly zero for 10 steps (warm-up), then noise of scale 2 around 5
    ref = [
        np.r_[np.zeros(10), 5 + 2 * rng.normal(size=int(rng.integers(50, 60)))] for _ in range(40)
    ]
    c = ConformalCalibrator(0.1, band="progress", smooth_steps=2).fit(
        nominal_traces(rng, 20), reference_scores=ref
    )
    loc, scale = c.band_location_, c.band_scale_
    assert np.allclose(loc[:8], 0.0) and abs(np.median(loc[20:50]) - 5) < 0.3
    # the zero stretch has no spread: floored at scale_floor x the pooled spread, not ~0
    pooled = np.concatenate(ref)
    floor = 0.1 * (np.quantile(pooled, 0.9) - np.median(pooled))
    assert np.allclose(scale[:8], floor) and floor > 0.1
    # q90 - median of N(0, 2^2) is 2 * 1.2816
    assert abs(np.median(scale[20:50]) - 2 * 1.2816) < 0.4
    # horizon: need max(3, 40/4) = 10 traces alive; beyond it the last value is held
    assert c.band_location_.size <= 70
    long = np.full(200, 5.0)
    z = c.standardise(long)
    assert z[150] == z[199] == (5.0 - loc[-1]) / scale[-1]
    assert np.isfinite(c.statistic(long)).all()


def test_progress_band_is_one_sided():
    """Scores far *below* nominal never alarm (FAIL-Detect's lower band is not used)."""
    rng = np.random.default_rng(2)
    c = _fit(dict(band="progress"), rng)
    for s in nominal_traces(rng, 20):
        assert c.first_alarm(s - 100.0) is None


def test_progress_band_needs_reference():
    with pytest.raises(ConfigError, match="needs reference_scores"):
        ConformalCalibrator(0.1, band="progress").fit([np.zeros(5)] * 10)
    with pytest.raises(ConfigError, match="reference score trace 1 has non-finite"):
        ConformalCalibrator(0.1, band="progress").fit(
            [np.zeros(5)] * 10, reference_scores=[np.zeros(3), np.array([np.inf])]
        )


def test_fps_maps_seconds_since_start():
    ref = [np.r_[np.zeros(10), np.full(10, 10.0)] + 0.1 * k for k in range(10)]  # 10 fps: 1 s
    c = ConformalCalibrator(0.2, band="progress", smooth_steps=0).fit(
        [np.zeros(20)] * 9, reference_scores=ref, fps=10.0
    )
    s = np.full(40, 10.0)  # an episode at 20 fps: band step = floor(t / 2)
    np.testing.assert_array_equal(c.standardise(s, fps=20.0)[::2], c.standardise(s[:20]))
    assert c.standardise(s, fps=20.0)[19] == c.standardise(s)[9]


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: "-".join(f"{v}" for v in c.values()))
def test_stream_equals_batch(cfg):
    rng = np.random.default_rng(11)
    c = _fit(cfg, rng)
    for s in [*nominal_traces(rng, 5), np.r_[nominal_traces(rng, 1)[0], np.full(60, 9.0)]]:
        st = c.stream()
        out = [st.update(v) for v in s]
        np.testing.assert_array_equal([w for w, _ in out], c.statistic(s))
        assert [a for _, a in out] == c.decide(s).tolist()


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: "-".join(f"{v}" for v in c.values()))
def test_round_trip_every_field(cfg):
    rng = np.random.default_rng(12)
    c = _fit(cfg, rng)
    d = c.to_dict()
    text = json.dumps(d, allow_nan=False)  # strict JSON
    c2 = ConformalCalibrator.from_dict(json.loads(text))
    assert c2.to_dict() == d
    s = nominal_traces(rng, 1)[0]
    np.testing.assert_array_equal(c2.statistic(s), c.statistic(s))


def test_max_band_record_extends_the_old_one():
    scores = [np.array([0.0, float(v)]) for v in range(1, 21)]
    c = ConformalCalibrator(0.1).fit(scores)
    d = c.to_dict()
    old = {k: d[k] for k in ("alpha", "threshold", "n", "rank", "calibration_maxima")}
    assert old == {
        "alpha": 0.1,
        "threshold": 19.0,
        "n": 20,
        "rank": 19,
        "calibration_maxima": [float(v) for v in range(1, 21)],
    }
    legacy = ConformalCalibrator.from_dict(old)  # a file from before bands
    assert legacy.band == "max" and legacy.persist == 1 and legacy.threshold_ == 19.0
    assert legacy.decide(np.array([19.0, 19.5])).tolist() == [False, True]
    with pytest.warns(UserWarning):
        inf = ConformalCalibrator(0.05).fit(scores[:5])
    assert (
        ConformalCalibrator.from_dict(json.loads(json.dumps(inf.to_dict()))).threshold_ == math.inf
    )


def _good_record():
    rng = np.random.default_rng(3)
    return _fit(dict(band="progress", persist=2), rng, n_cal=12, alpha=0.2).to_dict()


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("threshold", "abc", "'threshold' must be a finite number or null"),
        ("threshold", float("nan"), "'threshold' must be a finite number"),
        ("alpha", 1.5, "alpha must be in"),
        ("alpha", True, "'alpha' must be a finite number"),
        ("band", "wide", "'band' must be one of max, progress"),
        ("persist", 0, "'persist' must be an integer >= 1"),
        ("persist_window", 1, "persist_window must be an integer >= persist"),
        ("n", "12", "'n' must be an integer >= 1"),
        ("rank", 3, "'rank' is 3, but n=12 and alpha=0.2 give 11"),
        ("calibration_maxima", [1.0, 2.0], "'calibration_maxima' has 2 entries, expected 12"),
        ("calibration_maxima", "x", "'calibration_maxima' must be a list"),
        ("peak_steps", [0.5] * 12, "'peak_steps' must be a list of integers >= 0"),
        ("peak_values", [1.0], "'peak_values' has 1 entries, expected 12"),
        ("band_scale", [1.0], "'band_scale' has 1 entries"),
        ("band_scale", None, "'band_scale' must be a list"),
        ("band_location", [None], "'band_location' must be a list of numbers"),
        ("floor", 1e9, "'floor' .* must not exceed"),
        ("fps", -3, "'fps' must be a finite number > 0 or null"),
    ],
)
def test_from_dict_rejects_bad_fields(field, value, match):
    d = _good_record()
    d[field] = value
    with pytest.raises(DatasetError, match=match) as e:
        ConformalCalibrator.from_dict(d)
    assert "\n" not in str(e.value) and str(e.value).startswith("calibration: ")


def test_from_dict_missing_field_and_not_an_object():
    d = _good_record()
    del d["n"]
    with pytest.raises(DatasetError, match="missing field 'n'"):
        ConformalCalibrator.from_dict(d)
    with pytest.raises(DatasetError, match="expected a JSON object"):
        ConformalCalibrator.from_dict([1, 2])  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(band="wide"), "band must be one of"),
        (dict(persist=0), "persist must be an integer >= 1"),
        (dict(persist=2.5), "persist must be an integer"),
        (dict(persist=3, persist_window=2), "persist_window must be an integer >= persist"),
        (dict(alpha="x"), "alpha must be a finite number"),
        (dict(scale_quantile=0.4), "scale_quantile must be in"),
        (dict(scale_floor=0), "scale_floor must be > 0"),
        (dict(smooth_steps=-1), "smooth_steps must be an integer >= 0"),
    ],
)
def test_bad_constructor_values_fail_at_fit(kw, match):
    c = ConformalCalibrator(**({"alpha": 0.1} | kw))  # no work in __init__
    with pytest.raises(ConfigError, match=match):
        c.fit([np.zeros(5)] * 10, reference_scores=[np.zeros(5)] * 3)


# ============================================================================= peaks (item 1)
def test_peak_records_in_fit_order():
    rng = np.random.default_rng(4)
    traces = nominal_traces(rng, 15)
    for cfg in CONFIGS:
        c = _fit(cfg, rng, cal=traces, alpha=0.2)
        stats = [c.statistic(s) for s in traces]
        assert c.peak_steps_.tolist() == [int(np.argmax(w)) for w in stats]
        np.testing.assert_array_equal(c.peak_values_, [w.max() for w in stats])
        np.testing.assert_array_equal(np.sort(c.peak_values_), c.calibration_maxima_)
    flat = ConformalCalibrator(0.2).fit(traces)
    assert (flat.peak_steps_ < 3).mean() > 0.8  # the warm-up spike sets the flat maxima
    prog = _fit(dict(band="progress"), rng, cal=traces, alpha=0.2)
    assert (prog.peak_steps_ < 3).mean() < 0.5


EVENTS = [
    {"event": "task_start", "frame": 1, "obj": "can", "step": 0, "task": 0},
    {"event": "grasp", "frame": 5, "obj": "can", "step": 10, "task": 0},
    {"event": "inject_drop", "frame": 6, "step": 12},  # a mark: no phase change
    {"event": "release", "frame": 8, "obj": "can", "step": 16, "task": 0},
    {"event": "done", "frame": 11, "obj": None, "step": 22, "task": -1},
]


def test_step_phases_from_events():
    phases, objs = step_phases(EVENTS, 13)
    assert phases == ["start"] + ["reach"] * 4 + ["carry"] * 3 + ["release"] * 3 + ["done"] * 2
    assert objs == [None] + ["can"] * 10 + [None] * 2
    assert step_phases(None, 3) == (["unknown"] * 3, [None] * 3)
    assert step_phases(list(reversed(EVENTS)), 13)[0] == phases  # order of the log is irrelevant


def test_calibration_peaks_records():
    from watchdog.testing.toy import toy_dataset

    nom, _ = toy_dataset(6, 0, seed=1)
    eps = [ep.replace(meta={**ep.meta, "events": EVENTS}) for ep in nom]
    scores = [np.zeros(ep.T) for ep in eps]
    for i, s in enumerate(scores):
        s[5 + i] = 1.0 + i  # peaks at steps 5..10
    c = ConformalCalibrator(0.2).fit(scores)
    recs = calibration_peaks(c, eps)
    assert [r["step"] for r in recs] == list(range(5, 11))
    assert [r["phase"] for r in recs] == ["carry"] * 3 + ["release"] * 3
    assert recs[0]["object"] == "can" and recs[0]["time_s"] == 5 / eps[0].fps
    assert [r["sets_threshold"] for r in recs] == [v >= c.threshold_ for v in range(1, 7)]
    with pytest.raises(ConfigError, match="6 episodes given|the calibrator saw 6"):
        calibration_peaks(c, eps[:3])


# ============================================================================ real sim scores
sim_tasks = pytest.importorskip("sim_tasks")


@pytest.fixture(scope="module")
def sim_scores():
    """TPC (scene frame) on short conveyor rollouts: 10 train, 46 held-out nominal score traces,
    and out-of-fold training scores as the band's reference."""
    from watchdog.detectors.fusion import out_of_fold_scores
    from watchdog.detectors.registry import make_detector

    scene = sim_tasks.make_scene("conveyor_sorting")
    eps = [sim_tasks.rollout(scene, 500 + s, max_frames=90) for s in range(56)]
    det = make_detector("tpc", preset="scene").fit(eps[:10])
    ref = out_of_fold_scores(det, eps[:10], n_folds=3)
    return [det.score(ep) for ep in eps[10:]], ref, eps[0].fps


@pytest.mark.parametrize("cfg", CONFIGS[:4], ids=lambda c: "-".join(f"{v}" for v in c.values()))
def test_false_alarm_rate_on_sim_scores(cfg, sim_scores):
    """Random calibration/test splits of a fixed pool of nominal sim traces: by exchangeability
    the expected FAR is exactly (n + 1 − k) / (n + 1) without ties, <= alpha."""
    scores, ref, fps = sim_scores
    alpha, n_cal, n_rep = 0.2, 20, 300
    rng = np.random.default_rng(21)
    rates = []
    for _ in range(n_rep):
        idx = rng.permutation(len(scores))
        c = ConformalCalibrator(alpha, **cfg).fit([scores[i] for i in idx[:n_cal]], ref, fps)
        rates.append(np.mean([c.first_alarm(scores[i]) is not None for i in idx[n_cal:]]))
    k = math.ceil((n_cal + 1) * (1 - alpha))
    expected = (n_cal + 1 - k) / (n_cal + 1)
    sd = np.std(rates) / math.sqrt(n_rep)
    assert np.mean(rates) <= alpha + 4 * sd
    assert abs(np.mean(rates) - expected) < 4 * sd + 1e-9, (np.mean(rates), expected)


@pytest.mark.parametrize("cfg", CONFIGS[1:], ids=lambda c: "-".join(f"{v}" for v in c.values()))
def test_online_monitor_alarms_with_the_calibrator_stream(cfg, toy_data):
    from watchdog.detectors.fusion import out_of_fold_scores
    from watchdog.detectors.registry import make_detector
    from watchdog.online.monitor import OnlineMonitor

    nom, fail = toy_data
    det = make_detector("tpc").fit(nom[:6])
    ref = out_of_fold_scores(det, nom[:6], n_folds=3)
    cal = ConformalCalibrator(0.2, **cfg).fit([det.score(ep) for ep in nom[6:]], ref, nom[0].fps)
    mon = OnlineMonitor(det, cal)
    for ep in fail[:3]:
        log = mon.run(ep)
        batch = det.score(ep)
        np.testing.assert_array_equal(log.statistics, cal.statistic(batch, ep.fps))
        assert log.alarms == cal.decide(batch, ep.fps).tolist()
        assert log.first_alarm == cal.first_alarm(batch, ep.fps)


@settings(max_examples=60, deadline=None)
@given(
    z=hnp.arrays(np.float64, st.integers(1, 30), elements=st.floats(-1e6, 1e6)),
    k=st.integers(1, 5),
    extra=st.integers(0, 4),
)
def test_kth_largest_windows_matches_brute_force(z, k, extra):
    n = k + extra
    got = kth_largest_windows(z, k, n)
    for t in range(z.size):
        win = sorted(z[max(0, t - n + 1) : t + 1], reverse=True)
        assert got[t] == (win[k - 1] if len(win) >= k else -np.inf)
    # and the alarm rule it encodes: W_t > η iff at least k of the last n exceed η
    eta = float(np.median(z))
    for t in range(z.size):
        above = int((z[max(0, t - n + 1) : t + 1] > eta).sum())
        assert (got[t] > eta) == (above >= k)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**16), k=st.integers(1, 4), extra=st.integers(0, 3), prog=st.booleans())
def test_stream_equals_batch_property(seed, k, extra, prog):
    rng = np.random.default_rng(seed)
    cal = ConformalCalibrator(
        0.2, band="progress" if prog else "max", persist=k, persist_window=k + extra
    ).fit(nominal_traces(rng, 10), reference_scores=nominal_traces(rng, 6), fps=15.0)
    s = rng.normal(size=int(rng.integers(1, 130))) * 3
    st_ = cal.stream(fps=30.0)
    np.testing.assert_array_equal([st_.update(v)[0] for v in s], cal.statistic(s, fps=30.0))
