import dataclasses
import json
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.metrics import average_precision_score, matthews_corrcoef

from watchdog.cli import main
from watchdog.core.episode import NOMINAL
from watchdog.evaluation.metrics import (
    average_precision,
    binary_metrics,
    episode_metrics,
    evaluate_scores,
    max_mcc,
)
from watchdog.io.dataset import write_split
from watchdog.testing.toy import toy_dataset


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
    # nominal quiet, nominal alarmed, failure detected at +2, failure alarmed early, missed
    m = episode_metrics([None, None, 10, 10, 10], [None, 3, 12, 5, None], [10.0] * 5)
    assert m["early_alarm_rate"] == pytest.approx(1 / 3)
    assert m["nominal_false_alarm_rate"] == 0.5
    assert m["false_alarm_rate"] == pytest.approx(2 / 5)  # the nominal alarm and the early one
    assert m["detection_rate"] == pytest.approx(1 / 3) and m["miss_rate"] == pytest.approx(1 / 3)
    assert m["median_delay_s"] == pytest.approx(0.2)
    assert np.isnan(m["benign_false_alarm_rate"]) and m["n_benign"] == 0


def test_episode_metrics_nominal_benign_and_onset_zero():
    onsets = [None, None, None, 10, 10, 10, 10, 0]
    alarms = [None, 3, 7, 12, 5, None, 9, 0]
    benign = [False, False, True, False, False, False, False, False]
    m = episode_metrics(onsets, alarms, [10.0] * 8, benign)
    assert (m["n_nominal"], m["n_benign"], m["n_failure"]) == (2, 1, 5)
    assert m["nominal_false_alarm_rate"] == 0.5 and m["benign_false_alarm_rate"] == 1.0
    assert m["detection_rate"] == pytest.approx(2 / 5)  # step 12 and the onset-0 alarm at 0
    assert m["early_alarm_rate"] == pytest.approx(2 / 5)
    # the onset-0 failure has no step on which to alarm early: out of the FAR's denominator
    assert m["false_alarm_rate"] == pytest.approx((1 + 1 + 2) / (2 + 1 + 4))
    assert m["median_delay_s"] == pytest.approx(0.1)


def _recount(onsets, alarms, fps, benign):
    """The episode block re-counted with numpy masks (-1 stands for None)."""
    on = np.array([-1 if o is None else o for o in onsets])
    al = np.array([-1 if a is None else a for a in alarms])
    ben = np.array(benign, bool)
    fail, alarmed = on >= 0, al >= 0
    early = fail & alarmed & (al < on)
    det = fail & alarmed & (al >= on)
    nom = ~fail & ~ben
    bgn = ~fail & ben
    could = ~fail | (on > 0)
    delays = ((al - on) / np.asarray(fps))[det]

    def rate(k, n):
        return k.sum() / n.sum() if n.sum() else float("nan")

    return {
        "detection_rate": rate(det, fail),
        "early_alarm_rate": rate(early, fail),
        "miss_rate": rate(fail & ~alarmed, fail),
        "nominal_false_alarm_rate": rate(nom & alarmed, nom),
        "benign_false_alarm_rate": rate(bgn & alarmed, bgn),
        "false_alarm_rate": rate((~fail & alarmed) | early, could),
        "median_delay_s": float(np.median(delays)) if delays.size else float("nan"),
        "n_failure": int(fail.sum()),
        "n_nominal": int(nom.sum()),
        "n_benign": int(bgn.sum()),
    }


def _assert_block(got, want):
    for k, v in want.items():
        if isinstance(v, float) and np.isnan(v):
            assert np.isnan(got[k]), k
        else:
            assert got[k] == pytest.approx(v, abs=1e-12), k


@st.composite
def _episode_outcomes(draw):
    T = draw(st.integers(1, 30))
    onset = draw(st.none() | st.integers(0, T - 1))
    alarm = draw(st.none() | st.integers(0, T - 1))
    return onset, alarm, draw(st.sampled_from([10.0, 25.0])), draw(st.booleans())


@settings(max_examples=200, deadline=None)
@given(st.lists(_episode_outcomes(), max_size=25))
def test_episode_metrics_matches_recount(rows):
    onsets, alarms, fps, benign = (list(c) for c in zip(*rows, strict=True)) if rows else [[]] * 4
    m = episode_metrics(onsets, alarms, fps, benign)
    _assert_block(m, _recount(onsets, alarms, fps, benign))
    if m["n_failure"]:  # every failure episode has exactly one outcome
        total = m["detection_rate"] + m["early_alarm_rate"] + m["miss_rate"]
        assert total == pytest.approx(1.0)


MODES = ("drop", "misplacement")
VARIATIONS = ("camera_shift", "distractor")


@st.composite
def _scored_episode(draw):
    """(episode-like namespace, scores): nominal, benign (1-2 variations) or a failure."""
    T = draw(st.integers(2, 15))
    kind = draw(st.sampled_from(["nominal", "benign", "failure"]))
    onset = draw(st.integers(0, T - 1)) if kind == "failure" else None
    benign = ()
    if kind == "benign":
        benign = tuple(sorted(draw(st.sets(st.sampled_from(VARIATIONS), min_size=1))))
    labels = np.zeros(T, np.int8) if onset is None else (np.arange(T) >= onset).astype(np.int8)
    ep = SimpleNamespace(
        labels=labels,
        onset_step=onset,
        failure=draw(st.sampled_from(MODES)) if onset is not None else NOMINAL,
        benign=benign,
        fps=10.0,
    )
    scores = np.array(draw(st.lists(st.integers(0, 9), min_size=T, max_size=T)), float)
    return ep, scores


def _recount_from_decisions(pairs, threshold):
    """Outcomes from the step decisions themselves, not from first alarms."""
    onsets, alarms = [], []
    for ep, s in pairs:
        d = s > threshold
        onsets.append(ep.onset_step)
        alarms.append(int(np.flatnonzero(d)[0]) if d.any() else None)
        if ep.onset_step is not None:  # early <=> an alarm strictly before the onset
            assert (alarms[-1] is not None and alarms[-1] < ep.onset_step) == bool(
                d[: ep.onset_step].any()
            )
    fps = [ep.fps for ep, _ in pairs]
    return _recount(onsets, alarms, fps, [bool(ep.benign) for ep, _ in pairs])


@settings(max_examples=120, deadline=None)
@given(st.lists(_scored_episode(), min_size=1, max_size=20), st.integers(0, 9))
def test_evaluate_scores_blocks_match_recount(pairs, threshold):
    eps = [ep for ep, _ in pairs]
    thr = threshold + 0.5  # integer scores: no ties at the threshold
    r = evaluate_scores(eps, [s for _, s in pairs], thr)
    _assert_block(r["episode"], _recount_from_decisions(pairs, thr))
    negatives = [p for p in pairs if p[0].onset_step is None]
    assert set(r["per_failure"]) == {ep.failure for ep in eps if ep.onset_step is not None}
    for mode, block in r["per_failure"].items():
        sub = [p for p in pairs if p[0].onset_step is not None and p[0].failure == mode]
        _assert_block(block["episode"], _recount_from_decisions(sub + negatives, thr))
    for var in {b for ep in eps for b in ep.benign}:
        sub = [p for p in negatives if var in p[0].benign]
        block = r["per_benign"][var]["episode"]
        _assert_block(block, _recount_from_decisions(sub, thr))
        assert block["n_nominal"] == 0 and np.isnan(block["nominal_false_alarm_rate"])
    if "none" in r["per_benign"]:
        plain = [p for p in negatives if not p[0].benign]
        _assert_block(r["per_benign"]["none"]["episode"], _recount_from_decisions(plain, thr))


def test_per_mode_and_per_benign_blocks_by_hand():
    def ep(onset, failure=NOMINAL, benign=()):
        lab = np.zeros(10, np.int8) if onset is None else (np.arange(10) >= onset).astype(np.int8)
        return SimpleNamespace(
            labels=lab, onset_step=onset, failure=failure, benign=benign, fps=5.0
        )

    def alarm_at(t):
        s = np.zeros(10)
        if t is not None:
            s[t] = 1.0
        return s

    cases = [
        (ep(None), None),  # nominal, quiet
        (ep(None), 2),  # nominal, false alarm
        (ep(None, benign=("distractor",)), 4),  # benign, false alarm
        (ep(None, benign=("camera_shift",)), None),  # benign, quiet
        (ep(5, "drop"), 3),  # early
        (ep(5, "drop"), 6),  # detected, 0.2 s
        (ep(5, "misplacement"), None),  # missed
    ]
    r = evaluate_scores([c[0] for c in cases], [alarm_at(c[1]) for c in cases], 0.5)
    drop = r["per_failure"]["drop"]["episode"]
    assert drop["early_alarm_rate"] == 0.5 and drop["detection_rate"] == 0.5
    assert drop["false_alarm_rate"] == pytest.approx(3 / 6)  # 2 negatives + 1 early, of 6
    assert drop["nominal_false_alarm_rate"] == 0.5 and drop["benign_false_alarm_rate"] == 0.5
    mis = r["per_failure"]["misplacement"]["episode"]
    assert mis["miss_rate"] == 1.0 and mis["early_alarm_rate"] == 0.0
    assert mis["false_alarm_rate"] == pytest.approx(2 / 5)
    assert r["per_benign"]["distractor"]["episode"]["benign_false_alarm_rate"] == 1.0
    assert r["per_benign"]["camera_shift"]["episode"]["benign_false_alarm_rate"] == 0.0
    assert r["per_benign"]["none"]["episode"]["nominal_false_alarm_rate"] == 0.5
    overall = r["episode"]
    assert overall["false_alarm_rate"] == pytest.approx(3 / 7)
    assert overall["early_alarm_rate"] == pytest.approx(1 / 3)
    assert overall["median_delay_s"] == pytest.approx(0.2)


def test_per_failure_breakdown_uses_all_negatives():
    nom, fail = toy_dataset(4, 3, seed=2)
    eps = nom + fail
    scores = [ep.labels.astype(float) + 0.01 * np.arange(ep.T) / ep.T for ep in eps]  # perfect
    r = evaluate_scores(eps, scores, threshold=0.5)
    assert r["step"]["aupr"] == pytest.approx(1.0) and r["step"]["max_mcc"] == pytest.approx(1.0)
    assert r["episode"]["detection_rate"] == 1.0 and r["episode"]["false_alarm_rate"] == 0.0
    mode = r["per_failure"]["misplacement"]
    assert mode["episode"]["n_nominal"] == 4 and mode["episode"]["n_failure"] == 3


def _cli_dataset(d):
    """Toy splits whose test set has every outcome: nominal, benign episodes that deviate
    (relabelled 18 px misplacements), failures, and failures whose labelled onset is moved
    to the last step, so an alarm at the real deviation comes early."""
    nom, fail = toy_dataset(40, 12, seed=5)
    benign = [
        dataclasses.replace(
            ep,
            labels=np.zeros_like(ep.labels),
            onset_step=None,
            failure=NOMINAL,
            benign=("shifted_goal",),
            episode_id=f"{ep.episode_id}-benign",
        )
        for ep in fail[:4]
    ]
    late = [
        dataclasses.replace(
            ep,
            labels=(np.arange(ep.T) == ep.T - 1).astype(np.int8),
            onset_step=ep.T - 1,
            episode_id=f"{ep.episode_id}-late",
        )
        for ep in fail[4:8]
    ]
    splits = {"train": nom[:15], "calib": nom[15:35], "test": nom[35:] + benign + late + fail[8:]}
    for split, eps in splits.items():
        write_split(d / f"{split}.h5", eps, meta={"split": split})
    return splits["test"]


def test_evaluate_json_carries_early_and_split_false_alarm_rates(tmp_path, capsys):
    test = _cli_dataset(tmp_path / "data")
    model, rec_path, scores_path = tmp_path / "tpc", tmp_path / "r.json", tmp_path / "s.npz"
    data = str(tmp_path / "data")
    assert main(["fit", "--detector", "tpc", "--data", data, "--out", str(model)]) == 0
    assert main(["calibrate", "--model", str(model), "--data", data, "--alpha", "0.1"]) == 0
    argv = ["evaluate", "--model", str(model), "--data", data, "--json", str(rec_path)]
    assert main([*argv, "--scores", str(scores_path)]) == 0
    out = capsys.readouterr().out
    assert "| early | FAR | FAR nom. | FAR benign |" in out and "benign:shifted_goal / tpc" in out
    rec = json.loads(rec_path.read_text())
    keys = {"early_alarm_rate", "nominal_false_alarm_rate", "benign_false_alarm_rate"}
    for block in [rec, *rec["per_failure"].values(), *rec["per_benign"].values()]:
        assert keys <= set(block["episode"])
    # re-count the record from the per-step alarms the CLI wrote next to it
    z = np.load(scores_path)
    alarms = []
    for i in range(len(test)):
        hit = np.flatnonzero(z["alarm"][z["episode_index"] == i])
        alarms.append(int(hit[0]) if hit.size else None)
    onsets = [ep.onset_step for ep in test]
    want = _recount(onsets, alarms, [ep.fps for ep in test], [bool(ep.benign) for ep in test])
    got = {k: (float("nan") if v is None else v) for k, v in rec["episode"].items()}
    _assert_block(got, want)
    # the data set is built so that each new rate is exercised, not vacuously zero
    assert rec["episode"]["early_alarm_rate"] > 0 and rec["episode"]["benign_false_alarm_rate"] > 0
    assert rec["episode"]["n_benign"] == 4 and rec["episode"]["n_nominal"] == 5
    assert rec["per_benign"]["shifted_goal"]["episode"]["nominal_false_alarm_rate"] is None
