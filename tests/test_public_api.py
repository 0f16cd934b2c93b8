"""The public API at the top of the package (issue 15): the README's names, used end to end.

Everything here goes through ``import watchdog as wd`` only, so a refactor that moves a module
but forgets the top-level name, or changes what the name does, fails here.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import watchdog as wd
from watchdog.testing.toy import toy_dataset

README_NAMES = (
    "Episode",
    "load_episodes",
    "write_dataset",
    "make_detector",
    "load_detector",
    "check_detector",
    "Detector",
    "ConformalCalibrator",
    "calibrate",
    "evaluate",
    "OnlineMonitor",
    "WatchdogError",
)


def test_every_readme_name_is_exported_and_documented() -> None:
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    for name in README_NAMES:
        assert name in wd.__all__, name
        assert getattr(wd, name) is not None
        assert f"`{name}`" in readme or f"wd.{name}" in readme, f"README does not list {name}"


def test_import_watchdog_stays_light() -> None:
    code = (
        "import sys, watchdog; "
        "print(','.join(m for m in ('torch', 'mujoco', 'cv2', 'matplotlib', 'sim_tasks', "
        "'failure_injectors') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_fit_calibrate_evaluate_and_monitor_through_the_top_level_names(tmp_path: Path) -> None:
    nominal, failures = toy_dataset(24, 4, seed=3)
    wd.write_dataset(
        {"train": nominal[:12], "calib": nominal[12:20], "test": nominal[20:] + failures},
        tmp_path / "d",
        "native",
    )
    train = wd.load_episodes(tmp_path / "d", "train")
    calib = wd.load_episodes(tmp_path / "d", "calib")
    test = wd.load_episodes(tmp_path / "d", "test")
    assert [e.episode_id for e in train] == [e.episode_id for e in nominal[:12]]

    det = wd.make_detector("tpc").fit(train)
    assert isinstance(det, wd.Detector)
    cal = wd.calibrate(det, calib, alpha=0.2)
    assert isinstance(cal, wd.ConformalCalibrator)
    record, scores = wd.evaluate(det, cal, test)
    assert record["detector"] == "tpc" and len(scores) == len(test)

    # the online monitor reproduces the batch scores step by step
    mon = wd.OnlineMonitor(det, cal)
    for ep, s in zip(test, scores, strict=True):
        log = mon.run(ep)
        np.testing.assert_allclose(log.scores, s, rtol=1e-9, atol=1e-9)

    # a saved model loads back through the registry to identical scores
    det.save(tmp_path / "m")
    again = wd.load_detector(tmp_path / "m")
    np.testing.assert_array_equal(again.score(test[-1]), det.score(test[-1]))


def test_check_detector_is_the_public_contract_check() -> None:
    nominal, _ = toy_dataset(6, 0, seed=1)
    report = wd.check_detector(wd.make_detector("ap-rms"), nominal, max_episodes=2)
    assert report is not None


def test_errors_share_one_public_base() -> None:
    with pytest.raises(wd.WatchdogError, match="unknown detector 'nope'"):
        wd.make_detector("nope")
    with pytest.raises(wd.DatasetError):
        wd.load_episodes("/nonexistent/dataset", "train")
