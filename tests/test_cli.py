"""The CLI contract: names, flags, JSON fields, one-line errors (run in-process through main)."""

import json

import numpy as np
import pytest
from conftest import write_toy_splits

from watchdog.cli import main


@pytest.fixture(scope="module")
def toy_dir(tmp_path_factory):
    return write_toy_splits(tmp_path_factory.mktemp("toy"), 45, 8, seed=11, n_train=15, n_calib=25)


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_info_json_fields(capsys, toy_dir):
    code, out, _ = _run(capsys, "info", toy_dir, "--json")
    assert code == 0
    m = json.loads(out)
    test = m["splits"]["test"]
    assert test["n_episodes"] == 13 and test["task"] == "toy_pick_place"
    row = test["episodes"][-1]
    assert set(row) >= {
        "episode_id",
        "task",
        "failure",
        "benign",
        "onset_step",
        "T",
        "fps",
        "seed",
        "sha256",
    }
    assert row["failure"] == "misplacement" and isinstance(row["onset_step"], int)
    code, out, _ = _run(capsys, "info", toy_dir / "train.h5")
    assert code == 0 and "15 episodes" in out


def test_fit_calibrate_evaluate(capsys, toy_dir, tmp_path):
    model = tmp_path / "tpc"
    assert _run(capsys, "fit", "--detector", "tpc", "--data", toy_dir, "--out", model)[0] == 0
    code, out, err = _run(capsys, "evaluate", "--model", model, "--data", toy_dir)
    assert code == 1 and "not calibrated" in err and len(err.strip().splitlines()) == 1
    code, out, _ = _run(capsys, "calibrate", "--model", model, "--data", toy_dir, "--alpha", "0.1")
    assert code == 0 and "threshold=" in out
    rec_path, scores_path = tmp_path / "r.json", tmp_path / "s.npz"
    code, out, _ = _run(
        capsys,
        "evaluate",
        "--model",
        model,
        "--data",
        toy_dir,
        "--json",
        rec_path,
        "--scores",
        scores_path,
    )
    assert code == 0 and "| tpc |" in out
    rec = json.loads(rec_path.read_text())
    assert {"detector", "task", "alpha", "threshold", "step", "episode", "per_failure"} <= set(rec)
    assert set(rec["step"]) >= {"aupr", "max_mcc", "tpr", "tnr", "mcc"}
    assert set(rec["episode"]) >= {"detection_rate", "false_alarm_rate", "median_delay_s"}
    assert "misplacement" in rec["per_failure"]
    z = np.load(scores_path)
    assert set(z.files) >= {
        "episode_index",
        "step",
        "score",
        "label",
        "alarm",
        "episode_id",
        "failure",
    }
    assert z["score"].shape == z["label"].shape == z["step"].shape
    np.testing.assert_array_equal(z["alarm"], z["score"] > rec["threshold"])


@pytest.mark.parametrize(
    "argv, needle",
    [
        (
            ["fit", "--detector", "nope", "--data", "{d}", "--out", "{t}/m"],
            "unknown detector 'nope'",
        ),
        (
            ["fit", "--detector", "tpc", "--data", "{t}/missing", "--out", "{t}/m"],
            "no such dataset",
        ),
        (["info", "{t}"], "no train/calib/test .h5"),
        (["evaluate", "--model", "{t}", "--data", "{d}"], "not a saved model"),
        (["calibrate", "--model", "{t}/m2", "--data", "{d}", "--alpha", "2"], "not a saved model"),
    ],
)
def test_one_line_errors(capsys, toy_dir, tmp_path, argv, needle):
    code, _, err = _run(capsys, *[a.format(d=toy_dir, t=tmp_path) for a in argv])
    assert code == 1
    assert needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_help_for_every_command(capsys):
    for cmd in (
        "generate",
        "info",
        "fit",
        "calibrate",
        "evaluate",
        "benchmark",
        "report",
        "track",
        "monitor",
        "convert",
    ):
        with pytest.raises(SystemExit) as e:
            main([cmd, "--help"])
        assert e.value.code == 0
    capsys.readouterr()
