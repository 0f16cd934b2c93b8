"""End to end: ``watchdog monitor`` watches a live MuJoCo rollout (generate -> fit -> calibrate ->
monitor), safe-stops at the first alarm and writes its JSON summary."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import fit_live_tpc, run_monitor

import failure_injectors as fi
from watchdog.calibration.conformal import ConformalCalibrator
from watchdog.cli import main
from watchdog.evaluation.pipeline import load_model, save_calibration

TASK = "conveyor_sorting"  # the shorter episodes
# Not the camera's default 256x256: the live rollout must use the model's image size, or every
# pixel track is out of distribution and the monitor alarms at step 0.
SIZE = (96, 128)
SEED = 2  # a misplacement whose onset comes early in the episode
STEP = re.compile(r"^step +(\d+) +score +(\S+) +statistic +(\S+) +threshold +(\S+)( +ALARM)?$")


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return fit_live_tpc(tmp_path_factory.mktemp("monitor"), TASK, SIZE)


@pytest.fixture(scope="module")
def injected():
    """The same injected episode, rolled out offline in full (no monitor)."""
    return fi.make_episode(TASK, SEED, "misplacement", image_size=SIZE)


def _monitor(capsys, model: Path, out: Path, *args: str) -> tuple[dict, str, str]:
    return run_monitor(capsys, TASK, model, out, *args)


def test_safe_stop_at_the_alarm_after_an_injected_misplacement(capsys, tmp_path, model, injected):
    det, cal = load_model(model)
    s, stdout, stderr = _monitor(
        capsys, model, tmp_path / "m.json", "--inject", "misplacement", "--seed", str(SEED)
    )
    onset = injected.onset_step
    assert onset is not None and s["onset_step"] == onset  # the true onset, from the full rollout
    alarm = s["alarm_step"]
    assert alarm is not None and onset <= alarm < injected.T - 1
    # the rollout itself stopped at the alarm step: nothing after it was simulated or monitored
    assert s["stopped_at_step"] == alarm and s["stopped_early"] is True
    assert s["steps"] == alarm + 1 and s["delay_steps"] == alarm - onset
    assert s["task"] == TASK and s["detector"] == "tpc" and s["inject"] == "misplacement"
    assert s["benign"] == [] and s["seed"] == SEED and s["threshold"] == cal.threshold_
    assert 0 <= s["latency_ms_p50"] <= s["latency_ms_p99"]
    # one streamed line per monitored step; only the last one alarms
    rows = [STEP.match(line) for line in stdout.splitlines()]
    assert all(rows) and [int(r[1]) for r in rows] == list(range(alarm + 1))
    assert [bool(r[5]) for r in rows] == [False] * alarm + [True]
    assert all(r[4] == f"{cal.threshold_:.4f}" for r in rows)
    # the live scores are the offline causal scores of the full episode, up to the alarm, and
    # the statistic is the calibrator's offline decision rule on them (the score itself here)
    offline = det.score(injected)
    np.testing.assert_allclose([float(r[2]) for r in rows], offline[: alarm + 1], atol=1e-4)
    assert cal.band == "max" and cal.persist == 1 and all(r[2] == r[3] for r in rows)
    # the alarm's entity ranking: the offline attribution at the alarm step, gripper unranked
    ents = s["alarm_entities"]
    row = det.entity_scores(injected)[alarm]
    names = [n for n in injected.entity_names if "gripper" not in n]
    want = sorted(names, key=lambda n: -row[injected.entity_names.index(n)])
    assert [e["entity"] for e in ents] == want
    np.testing.assert_allclose(
        [e["score"] for e in ents], [row[injected.entity_names.index(n)] for n in want], atol=1e-4
    )
    assert cal.first_alarm(offline, fps=injected.fps) == alarm
    top3 = ", ".join(f"{e['entity']} {e['score']:.3f}" for e in ents[:3])
    assert stderr.strip() == (
        f"alarm at step {alarm} [entities: {top3}] (onset {onset}, {alarm + 1} steps, "
        f"p99 {s['latency_ms_p99']:.3f} ms/step)"
    )


def test_no_stop_runs_to_the_end_with_the_same_first_alarm(capsys, tmp_path, model, injected):
    stopped, _, _ = _monitor(
        capsys, model, tmp_path / "a.json", "--inject", "misplacement", "--seed", str(SEED)
    )
    s, stdout, _ = _monitor(
        capsys,
        model,
        tmp_path / "b.json",
        "--inject",
        "misplacement",
        "--seed",
        str(SEED),
        "--no-stop",
        "--quiet",
    )
    assert stdout == ""  # --quiet
    assert s["alarm_step"] == stopped["alarm_step"]  # causal: later steps cannot move it
    assert s["stopped_at_step"] is None and s["stopped_early"] is False
    assert s["steps"] == injected.T and s["onset_step"] == injected.onset_step


def test_nominal_rollout_raises_no_alarm(capsys, tmp_path, model):
    s, _, stderr = _monitor(capsys, model, tmp_path / "n.json", "--seed", "0", "--quiet")
    nominal = fi.make_episode(TASK, 0, image_size=SIZE)
    assert s["alarm_step"] is None and s["onset_step"] is None and s["delay_steps"] is None
    assert s["inject"] is None and s["stopped_at_step"] is None and not s["stopped_early"]
    assert s["steps"] == nominal.T and s["alarm_entities"] is None  # no alarm, no ranking
    assert stderr.startswith(f"no alarm (onset None, {nominal.T} steps")
    # --fps reaches the rollout: half the scene's 30 fps, about half the steps
    slow, _, _ = _monitor(
        capsys, model, tmp_path / "s.json", "--seed", "0", "--quiet", "--fps", "15"
    )
    assert slow["steps"] == fi.make_episode(TASK, 0, image_size=SIZE, fps=15).T < nominal.T


def test_rate_defaults_to_the_calibration_fps(capsys, tmp_path, model):
    """A calibration fitted with a frame rate sets the live recording rate."""
    m = tmp_path / "m15"
    shutil.copytree(model, m)
    traces = [np.linspace(0.0, 1.0, 40) + k for k in range(4)]
    save_calibration(m, ConformalCalibrator(0.2).fit(traces, fps=15.0))
    s, _, _ = _monitor(capsys, m, tmp_path / "f.json", "--seed", "0", "--quiet", "--no-stop")
    assert s["steps"] == fi.make_episode(TASK, 0, image_size=SIZE, fps=15).T


def test_render_monitors_mask_centroids(capsys, tmp_path, model, injected):
    s, _, _ = _monitor(
        capsys,
        model,
        tmp_path / "r.json",
        "--inject",
        "misplacement",
        "--seed",
        str(SEED),
        "--render",
        "--quiet",
    )
    assert s["onset_step"] == injected.onset_step <= s["alarm_step"] < injected.T - 1
    assert s["stopped_at_step"] == s["alarm_step"] and s["steps"] == s["alarm_step"] + 1


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--seed", "-1"], "--seed -1: must be >= 0"),
        (["--fps", "0"], "--fps 0.0: must be a positive number"),
        (["--fps", "nan"], "--fps nan: must be a positive number"),
        (["--inject", "order_violation"], "order_violation"),
        (["--benign", "nope"], "unknown benign variation 'nope'"),
    ],
)
def test_bad_arguments_give_one_line(capsys, tmp_path, model, args, needle):
    capsys.readouterr()
    out = tmp_path / "x.json"
    code = main(["monitor", "--task", TASK, "--model", str(model), "--json", str(out), *args])
    err = capsys.readouterr().err
    assert code == 1 and needle in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_wrong_task_and_uncalibrated_model_give_one_line(capsys, tmp_path, model):
    capsys.readouterr()
    assert main(["monitor", "--task", "table_setting", "--model", str(model)]) == 1
    err = capsys.readouterr().err
    assert "fitted on 'conveyor_sorting'" in err and len(err.strip().splitlines()) == 1
    raw = tmp_path / "raw"
    data = model.parent / "data"
    assert main(["fit", "--detector", "tpc", "--data", str(data), "--out", str(raw)]) == 0
    capsys.readouterr()
    assert main(["monitor", "--task", TASK, "--model", str(raw)]) == 1
    err = capsys.readouterr().err
    assert "not calibrated" in err and len(err.strip().splitlines()) == 1


def test_the_loop_is_a_testbed_function(capsys, tmp_path, model):
    """failure_injectors.live runs the same loop without the CLI: same summary, same lines."""
    from failure_injectors.live import monitor_rollout
    from watchdog.online.monitor import OnlineMonitor

    cli, stdout, _ = _monitor(
        capsys, model, tmp_path / "c.json", "--inject", "misplacement", "--seed", str(SEED)
    )
    det, cal = load_model(model)
    s = monitor_rollout(OnlineMonitor(det, cal), TASK, inject="misplacement", seed=SEED)
    assert capsys.readouterr().out == stdout  # the streamed lines, printed by the loop
    timing = ("latency_ms_p50", "latency_ms_p99")
    assert json.loads(json.dumps(s)) | dict.fromkeys(timing) == cli | dict.fromkeys(timing)
