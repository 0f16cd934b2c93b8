"""OnlineMonitor equals batch scoring for every registered track detector (issue 6).

FIDeL reads video frames, not tracks; its stream == score check runs on rendered episodes in
tests/test_fidel.py.
"""

import numpy as np
import pytest

from watchdog.online import OnlineMonitor
from watchdog.pipeline import calibrate
from watchdog.registry import detector_class, detector_names, make_detector
from watchdog.synthetic import toy_dataset

TORCH = {n for n in detector_names() if n.startswith("gnnt") or n in ("ae-recon", "logpzo", "lopo")}
TRACK_DETECTORS = [n for n in detector_names() if n != "fidel"]


@pytest.fixture(scope="module")
def data():
    nom, fail = toy_dataset(30, 3, seed=8)
    return nom[:10], nom[10:30], fail + nom[28:]


@pytest.mark.parametrize("name", TRACK_DETECTORS)
def test_monitor_equals_batch(name, data):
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
    for ep in test[:2]:
        batch = det.score(ep)
        log = mon.run(ep)
        np.testing.assert_allclose(log.scores, batch, **tol)
        assert log.alarms == [bool(s > cal.threshold_) for s in log.scores]
        stopped = mon.run(ep, stop_at_alarm=True)
        if stopped.first_alarm is not None:
            assert len(stopped.scores) == stopped.first_alarm + 1


def test_monitor_rejects_bad_observations(data):
    from watchdog.errors import EpisodeError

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
