"""OnlineMonitor equals batch scoring for every registered track detector (issue 6).

FIDeL reads video frames, not tracks; its stream == score check runs on rendered episodes in
tests/test_fidel.py.
"""

import numpy as np
import pytest

from watchdog.detectors.base import gap_variants
from watchdog.detectors.registry import detector_class, detector_names, make_detector
from watchdog.evaluation.pipeline import calibrate
from watchdog.online.monitor import OnlineMonitor
from watchdog.testing.toy import toy_dataset

TORCH = {n for n in detector_names() if n.startswith("gnnt") or n in ("ae-recon", "logpzo", "lopo")}
TRACK_DETECTORS = [n for n in detector_names() if n != "fidel"]


@pytest.fixture(scope="module")
def data():
    nom, fail = toy_dataset(30, 3, seed=8)
    return nom[:10], nom[10:30], fail + nom[28:]


def _live(ep, fill):
    """The episode as a live tracker hands it over: ``fill`` (NaN, junk) at invalid steps."""
    return np.where(ep.valid[..., None], ep.positions, fill)


def _replay(mon, ep, pos, stop_at_alarm=False):
    mon.reset(ep)
    for t in range(ep.T):
        _, alarm = mon.update((pos[t], ep.valid[t]))
        if alarm and stop_at_alarm:
            break
    return mon.log


@pytest.mark.parametrize("name", TRACK_DETECTORS)
def test_monitor_equals_batch(name, data):
    """Offline score == OnlineMonitor replay, also on leading / interior / never-seen gaps whose
    invalid entries arrive as NaN or as junk (the monitor applies the one causal fill rule)."""
    train, calib, test = data
    det = (
        make_detector(name, preset="tiny", progress=False) if name in TORCH else make_detector(name)
    )
    assert detector_class(name).name == name
    det.fit(train)
    cal = calibrate(det, calib, alpha=0.2)
    mon = OnlineMonitor(det, cal)
    tol = (
        dict(rtol=1e-5, atol=1e-6) if name in TORCH else dict(rtol=1e-9, atol=1e-9)
    )  # float32 batching
    episodes = [*test[:2], *gap_variants(test)]
    assert all((~ep.valid).any() for ep in episodes[2:])
    rng = np.random.default_rng(0)
    for ep in episodes:
        batch = det.score(ep)
        log = mon.run(ep)
        np.testing.assert_allclose(log.scores, batch, **tol)
        assert log.alarms == [bool(s > cal.threshold_) for s in log.scores]
        if det.can_attribute():  # the per-step entity scores are the batch attribution
            ent = det.entity_scores(ep)
            np.testing.assert_allclose(np.stack(log.entity_scores), ent, **tol)
            t = int(np.argmax(ent[:, :2].sum(1)))
            assert [n for n, _ in mon.entity_ranking(t)] == sorted(
                ("a", "b"), key=lambda n: (-ent[t, ep.entity_names.index(n)], n)
            )  # the gripper is never ranked
        else:
            assert log.entity_scores == [] and mon.entity_ranking() is None
        for fill in (np.nan, rng.uniform(0, 128, size=ep.positions.shape)):
            live = _replay(mon, ep, _live(ep, fill))
            np.testing.assert_allclose(live.scores, batch, **tol)
            if det.can_attribute():
                np.testing.assert_allclose(np.stack(live.entity_scores), ent, **tol)


@pytest.mark.parametrize("name", ["tpc", "ap-rms", "gnnt"])
def test_monitor_alarm_and_safe_stop(name, data):
    """A threshold inside the score range must alarm, at the first step above it, and stop
    there; a threshold at the maximum never alarms (strict rule 1(S_t > η), B.4.3)."""
    train, calib, test = data
    det = (
        make_detector(name, preset="tiny", progress=False) if name in TORCH else make_detector(name)
    )
    det.fit(train)
    cal = calibrate(det, calib, alpha=0.2)
    ep = test[0]
    assert ep.is_failure
    batch = det.score(ep)
    assert batch.max() > batch.min()
    cal.threshold_ = float(0.5 * (batch.min() + batch.max()))
    expect = int(np.argmax(batch > cal.threshold_))
    stopped = OnlineMonitor(det, cal).run(ep, stop_at_alarm=True)
    assert stopped.first_alarm == expect
    assert len(stopped.scores) == expect + 1 and stopped.alarms[-1]
    assert not any(stopped.alarms[:-1])
    ent = det.entity_scores(ep)[expect]  # the ranking at the alarm, gripper left out
    names = [e["entity"] for e in stopped.alarm_entities]
    assert names == sorted(("a", "b"), key=lambda n: (-ent[ep.entity_names.index(n)], n))
    # the maximum itself is not above η: the maximum of the monitor's own statistic, since a
    # stream equals the batch score only to float reassociation (GnnT: ~1e-7, and the stream's
    # maximum can sit above the batch's)
    full = OnlineMonitor(det, cal).run(ep, stop_at_alarm=False)
    assert np.allclose(full.scores, batch, rtol=1e-5, atol=1e-6)
    cal.threshold_ = float(np.max(full.statistics))
    quiet = OnlineMonitor(det, cal).run(ep, stop_at_alarm=True)
    assert quiet.first_alarm is None and len(quiet.scores) == ep.T and not any(quiet.alarms)


def test_monitor_rejects_bad_observations(data):
    from watchdog.core.errors import EpisodeError

    train, calib, test = data
    det = make_detector("tpc").fit(train)
    mon = OnlineMonitor(det, calibrate(det, calib, 0.2))
    mon.reset(test[0])
    with pytest.raises(EpisodeError, match="positions must be"):
        mon.update((np.zeros((2, 2)), np.ones(2, bool)))
    with pytest.raises(EpisodeError, match="non-finite coordinate for entity 'a'"):
        mon.update((np.full((3, 2), np.nan), np.ones(3, bool)))
    pos = test[0].positions[0].copy()
    pos[1] = np.nan  # invalid and missing: filled with the last valid centroid
    s, _ = mon.update((pos, np.array([True, False, True])))
    assert np.isfinite(s)


def test_monitor_fill_is_the_one_rule():
    """OnlineMonitor's per-step fill == episode.forward_fill == CausalFill, on random gaps."""
    from watchdog.core.episode import CausalFill, forward_fill

    rng = np.random.default_rng(1)
    T, C = 40, 4
    valid = rng.random((T, C)) < 0.5
    valid[:, 3] = False  # never seen
    raw = np.where(valid[..., None], rng.uniform(0, 100, (T, C, 2)), np.nan)
    expect = forward_fill(raw, valid)
    fill = CausalFill(C)
    got = np.stack([fill.update(raw[t], valid[t]) for t in range(T)])
    np.testing.assert_array_equal(got, expect)

    class Echo:  # records what the detector's stream receives
        def __init__(self):
            self.seen = []

        def update(self, positions, valid):
            self.seen.append(np.array(positions))
            return 0.0

    class EchoDetector:
        def stream(self, template):
            self.echo = Echo()
            return self.echo

    from watchdog.calibration.conformal import ConformalCalibrator

    cal = ConformalCalibrator(0.5).fit([np.array([1.0])])  # η = 1; the monitor uses its stream

    from watchdog.testing.toy import toy_dataset

    (tpl,), _ = toy_dataset(1, 0, seed=0)
    tpl = tpl.replace(
        entity_names=tuple("abcd"),
        entity_classes=np.arange(4),
        positions=np.zeros((tpl.T, 4, 2)),
        valid=np.ones((tpl.T, 4), bool),
    )
    det = EchoDetector()
    mon = OnlineMonitor(det, cal)  # type: ignore[arg-type]
    mon.reset(tpl)
    junk = np.where(valid[..., None], raw, 1e6)  # finite junk at invalid steps is ignored too
    for t in range(T):
        mon.update((junk[t], valid[t]))
    np.testing.assert_array_equal(np.stack(det.echo.seen), expect)
