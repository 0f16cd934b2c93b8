"""``watchdog monitor --policy``: the monitor on top of the gymnasium env and its wrappers, with
the scripted expert or a learned policy in the loop (issue #19 item 3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from conftest import fit_live_tpc, run_monitor

from watchdog.cli import main
from watchdog.evaluation.pipeline import load_model
from watchdog.online.monitor import OnlineMonitor

TASK = "conveyor_sorting"  # the shorter episodes
SIZE = (96, 128)  # not the default 256 x 256: the env must take the detector's image size
SEED = 2  # a misplacement whose onset comes early (tests/test_monitor_cli.py)
TIMING = ("latency_ms_p50", "latency_ms_p99")


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return fit_live_tpc(tmp_path_factory.mktemp("monitor_env"), TASK, SIZE)


def _monitor(capsys, model: Path, out: Path, *args: str) -> tuple[dict, str, str]:
    return run_monitor(capsys, TASK, model, out, *args)


def _same(a: dict, b: dict) -> None:
    """Equal summaries, latencies aside (wall-clock) and the env path's extra keys."""
    drop = (*TIMING, "policy", "success")
    assert {k: v for k, v in a.items() if k not in drop} == {
        k: v for k, v in b.items() if k not in drop
    }


@pytest.mark.parametrize(
    "args",
    [
        ("--inject", "misplacement", "--seed", str(SEED)),  # safe stop at the alarm
        ("--seed", "0", "--no-stop"),  # nominal, to the end
        ("--inject", "misplacement", "--seed", str(SEED), "--render"),  # mask centroids
    ],
)
def test_expert_on_the_env_streams_the_rollout_loop(capsys, tmp_path, model, args) -> None:
    """--policy expert runs Watchdog(InjectFailure(WatchdogEnv)) and streams exactly the lines
    and summary of the rollout loop (same episodes, scores, alarm, onset, stop)."""
    old, old_out, old_err = _monitor(capsys, model, tmp_path / "a.json", *args)
    new, new_out, new_err = _monitor(
        capsys, model, tmp_path / "b.json", *args, "--policy", "expert"
    )
    assert new_out == old_out and new_out.count("\n") == old["steps"] > 10
    _same(old, new)
    assert new["policy"] == "expert"
    # the stderr line differs only in the p99 latency
    assert new_err.split("p99")[0] == old_err.split("p99")[0]
    if "--inject" in args:
        assert new["stopped_early"] and new["alarm_step"] == new["stopped_at_step"]
        assert new["success"] is False  # stopped before the task was done
    else:
        assert new["alarm_step"] is None and new["success"] is True


@pytest.mark.slow
def test_a_learned_policy_runs_in_the_loop(capsys, tmp_path, model) -> None:
    """A BCPolicy saved by the trainer drives the env under the watchdog; the streamed scores are
    the detector's offline scores of the episode that ran, and the first alarm safe-stops it."""
    pytest.importorskip("torch")
    from failure_injectors.live import monitor_env
    from sim_tasks.policies import BCPolicy, PolicyConfig, train_policy
    from watchdog.io.dataset import load_split

    train = load_split(model.parent / "data" / "train.h5")
    pdir = train_policy(train, PolicyConfig(TASK, steps=20, hidden=16)).save(tmp_path / "pol")
    s, stdout, _ = _monitor(
        capsys, model, tmp_path / "p.json", "--policy", str(pdir), "--max-frames", "90"
    )
    assert s["policy"] == str(pdir) and s["onset_step"] is None  # nominal: no injection
    assert stdout.count("\n") == s["steps"] >= 1
    det, cal = load_model(model)
    keep: list = []
    s2 = monitor_env(
        OnlineMonitor(det, cal), TASK, policy=BCPolicy.load(pdir), policy_name="p",
        echo=False, keep=keep, max_frames=90,
    )  # fmt: skip
    _same(s, s2)  # deterministic: the same run
    (ep,) = keep
    assert ep.T == s["steps"] <= 90 and ep.image_size == SIZE
    offline = det.score(ep)
    streamed = [float(line.split()[3]) for line in stdout.splitlines()]
    np.testing.assert_allclose(streamed, offline, atol=1e-4)  # the lines print 4 decimals
    # safe stop: with a threshold the run crosses, it ends at the alarming frame
    if s["alarm_step"] is None:
        k = next(k for k in range(10, ep.T) if offline[k] > offline[:k].max())
        cal.threshold_ = float(offline[:k].max())
        alarm = cal.first_alarm(offline, fps=ep.fps)
        assert alarm == k
        keep.clear()
        s3 = monitor_env(
            OnlineMonitor(det, cal), TASK, policy=BCPolicy.load(pdir), echo=False, keep=keep,
            max_frames=90,
        )  # fmt: skip
        assert s3["alarm_step"] == s3["stopped_at_step"] == alarm == keep[0].T - 1
        np.testing.assert_allclose(det.score(keep[0]), offline[: alarm + 1], atol=1e-12)
    else:  # the calibrated threshold already alarmed: the run ended there
        assert s["stopped_at_step"] == s["alarm_step"] == ep.T - 1


def test_a_policy_of_another_size_or_a_bad_directory_gives_one_line(
    capsys, tmp_path, model
) -> None:
    pytest.importorskip("torch")
    from sim_tasks.policies import PolicyConfig, train_policy
    from watchdog.io.dataset import load_split

    train = load_split(model.parent / "data" / "train.h5")
    policy = train_policy(train, PolicyConfig(TASK, steps=2, hidden=8))
    policy.config.image_size = (64, 64)
    pdir = policy.save(tmp_path / "small")
    for bad, needle in ((pdir, "trained on 'conveyor_sorting' at [64, 64] px"),
                        (tmp_path / "none", "cannot read the policy")):  # fmt: skip
        capsys.readouterr()
        code = main(["monitor", "--task", TASK, "--model", str(model), "--policy", str(bad)])
        err = capsys.readouterr().err
        assert code == 1 and needle in err and len(err.strip().splitlines()) == 1, err
    capsys.readouterr()
    assert main(["monitor", "--task", TASK, "--model", str(model), "--max-frames", "5"]) == 1
    err = capsys.readouterr().err
    assert "needs --policy" in err and len(err.strip().splitlines()) == 1
