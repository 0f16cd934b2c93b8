"""The CLI contract: names, flags, JSON fields, one-line errors (run in-process through main)."""

import json
import shutil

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
        (["calibrate", "--model", "{t}/m2", "--data", "{d}"], "not a saved model"),
        (["fit", "--detector", "tpc", "--data", "{d}", "--out", "{d}"], "not a saved model dir"),
        (
            ["fit", "--detector", "tpc", "--data", "{d}", "--out", "{d}/train.h5"],
            "not replacing it",
        ),
    ],
)
def test_one_line_errors(capsys, toy_dir, tmp_path, argv, needle):
    code, _, err = _run(capsys, *[a.format(d=toy_dir, t=tmp_path) for a in argv])
    assert code == 1
    assert needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _usage_error(argv):
    """Exit status and stderr of a command line argparse refuses (SystemExit, as argparse)."""
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in argv])
    return e.value.code


@pytest.fixture(scope="module")
def model_dir(toy_dir, tmp_path_factory):
    """A fitted and calibrated tpc model directory (copy it before corrupting it)."""
    m = tmp_path_factory.mktemp("model") / "tpc"
    assert main(["fit", "--detector", "tpc", "--data", str(toy_dir), "--out", str(m)]) == 0
    assert main(["calibrate", "--model", str(m), "--data", str(toy_dir), "--alpha", "0.1"]) == 0
    return m


def test_alpha_out_of_range_with_a_saved_model(capsys, toy_dir, model_dir):
    """--alpha is refused for itself, on a real model, before any episode is scored."""
    before = (model_dir / "calibration.json").read_text()
    for alpha in ("2", "0", "1", "-0.5", "nan", "x"):
        argv = ["calibrate", "--model", model_dir, "--data", toy_dir, "--alpha", alpha]
        assert _usage_error(argv) == 2
        line = _one_line(capsys.readouterr().err)
        assert "argument --alpha" in line and "(0, 1)" in line and repr(alpha) in line
    assert (model_dir / "calibration.json").read_text() == before  # nothing was written


@pytest.mark.parametrize(
    "params, needle",
    [
        ("{bad", "argument --params: not valid JSON"),
        ("[1]", "argument --params: expected a JSON object {...}, got a list"),
        ('"tpc"', "argument --params: expected a JSON object {...}, got a string"),
    ],
)
def test_params_not_a_json_object(capsys, toy_dir, tmp_path, params, needle):
    argv = ["fit", "--detector", "tpc", "--data", toy_dir, "--out", tmp_path / "m"]
    assert _usage_error([*argv, "--params", params]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("watchdog fit: error: ") and needle in line
    assert not (tmp_path / "m").exists()


@pytest.mark.parametrize(
    "detector, params, needle",
    [
        ("tpc", '{"nope": 1}', "unknown parameter 'nope'; known: corr_reg, corr_weight, decay"),
        ("tpc", '{"decay": "0.9"}', "parameter 'decay' must be a finite number, got \"0.9\""),
        ("tpc", '{"decay": true}', "parameter 'decay' must be a finite number, got true"),
        ("tpc", '{"decay": NaN}', "parameter 'decay' must be a finite number, got NaN"),
        ("tpc", '{"frame": null}', "parameter 'frame' must be a string, got null"),
        ("tpc", '{"decay": 5}', "decay must be in [0, 1)"),  # the range: the detector's check
        ("ap-rms", '{"n_resample": 2.5}', "parameter 'n_resample' must be an integer, got 2.5"),
        ("gnnt", '{"epochs": false}', "parameter 'epochs' must be an integer or null"),
        ("gnnt", '{"config": {"lr": "x"}}', "config key 'lr' must be a finite number"),
        ("gnnt", '{"config": {"zz": 1}}', "unknown config key 'zz'; known: batch_size"),
        ("gnnt", '{"config": {"pos_enc": [1]}}', "'pos_enc' must be a list of strings"),
        ("gnnt", '{"preset": "nope"}', "unknown preset 'nope'"),
    ],
)
def test_params_checked_against_the_detector(capsys, toy_dir, tmp_path, detector, params, needle):
    argv = ["fit", "--detector", detector, "--data", toy_dir, "--out", tmp_path / "m"]
    code, _, err = _run(capsys, *argv, "--params", params)
    assert code == 1 and needle in _one_line(err)
    assert not (tmp_path / "m").exists()


def test_params_int_for_float_is_accepted(capsys, toy_dir, tmp_path):
    argv = ["fit", "--detector", "tpc", "--data", toy_dir, "--out", tmp_path / "m"]
    assert _run(capsys, *argv, "--params", '{"decay": 0, "static_eps": 0.02}')[0] == 0
    params = json.loads((tmp_path / "m" / "detector.json").read_text())["params"]
    assert params["decay"] == 0 and params["static_eps"] == 0.02


def _edit(file, **fields):
    def f(m):
        obj = json.loads((m / file).read_text())
        (m / file).write_text(json.dumps(obj | fields))

    return f


def _write(file, data: bytes):
    return lambda m: (m / file).write_bytes(data)


@pytest.mark.parametrize(
    "corrupt, needle",
    [
        (_edit("calibration.json", threshold="high"), "calibration.json: field 'threshold' must"),
        (_edit("calibration.json", alpha=[0.1]), "calibration.json: field 'alpha' must be a"),
        (_edit("calibration.json", n="25"), "calibration.json: field 'n' must be an integer"),
        (_edit("calibration.json", rank=None), "calibration.json: field 'rank' must be an"),
        (_edit("calibration.json", calibration_maxima=[1, "a"]), "'calibration_maxima' must"),
        (_write("calibration.json", b"{oops"), "calibration.json: invalid JSON"),
        (_write("calibration.json", b"[1, 2]"), "calibration.json: expected a JSON object"),
        (_write("calibration.json", b"\xff\xfe"), "calibration.json: not a JSON text file"),
        (_edit("detector.json", entity_names="ab"), "'entity_names' must be a list of strings"),
        (_edit("detector.json", image_size=[480]), "'image_size' must be a list of 2 integers"),
        (_edit("detector.json", task=None), "detector.json: field 'task' must be a string"),
        (_edit("detector.json", format_version="1"), "'format_version' must be an integer"),
        (_edit("detector.json", name="zzz"), "detector.json: unknown detector 'zzz'"),
        (_edit("detector.json", params=[]), "detector.json: field 'params' must be an object"),
        (_edit("detector.json", params={"decay": "x"}), "params: parameter 'decay' must be"),
        (_edit("detector.json", params={"zz": 1}), "params: unknown parameter 'zz'"),
        (_write("detector.json", b"[]"), "detector.json: expected a JSON object of fields"),
        (lambda m: (m / "arrays.npz").unlink(), "arrays.npz: cannot read fitted arrays"),
        (_write("arrays.npz", b""), "corrupt tpc model (EOFError"),
        (_write("arrays.npz", b"PK\x03\x04junk"), "corrupt tpc model (BadZipFile"),
    ],
)
def test_corrupt_model_dir_one_line(capsys, toy_dir, model_dir, tmp_path, corrupt, needle):
    m = tmp_path / "m"
    shutil.copytree(model_dir, m)
    corrupt(m)
    code, _, err = _run(capsys, "evaluate", "--model", m, "--data", toy_dir)
    line = _one_line(err)
    assert code == 1 and line.startswith("watchdog: error: ") and needle in line
    assert str(m) in line  # names the input


@pytest.mark.parametrize(
    "argv, needle",
    [
        ([], "the following arguments are required: COMMAND"),
        (["nope"], "argument COMMAND: invalid choice: 'nope'"),
        (["fit", "--detector", "tpc"], "the following arguments are required: --data, --out"),
        (["info"], "the following arguments are required: path"),
        (["generate", "--task", "t", "--out", "o", "--train", "-1"], "argument --train: expected"),
        (["generate", "--task", "t", "--out", "o", "--workers", "0"], "argument --workers"),
        (["generate", "--task", "t", "--out", "o", "--seed", "x"], "argument --seed: expected"),
        (
            [
                "benchmark",
                "--task",
                "t",
                "--detectors",
                "tpc",
                "--out",
                "o",
                "--train-sizes",
                "5,x",
            ],
            "argument --train-sizes: expected comma-separated integers",
        ),
        (
            ["benchmark", "--task", "t", "--detectors", "tpc", "--out", "o", "--min-aupr", "inf"],
            "argument --min-aupr: expected a finite number",
        ),
        (["convert", "--to", "hdf9", "a", "b"], "argument --to: invalid choice: 'hdf9'"),
    ],
)
def test_bad_command_lines_one_line(capsys, argv, needle):
    assert _usage_error(argv) == 2
    line = _one_line(capsys.readouterr().err)
    assert needle in line and "(see 'watchdog" in line


VERB_NAMES = (
    "generate",
    "info",
    "fit",
    "calibrate",
    "evaluate",
    "benchmark",
    "report",
    "ablation",
    "track",
    "monitor",
    "convert",
    "suite",
    "policy",
)


def test_help_for_every_command(capsys):
    for cmd in [*VERB_NAMES, "suite list", "suite run", "policy train", "policy eval"]:
        with pytest.raises(SystemExit) as e:
            main([*cmd.split(), "--help"])
        assert e.value.code == 0
        assert capsys.readouterr().out.startswith(f"usage: watchdog {cmd} [-h]")


def test_root_help_lists_every_verb(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0
    listed = [ln.split()[0] for ln in out.splitlines() if ln[:4] == "    " and ln[4:5] != " "]
    assert tuple(listed) == VERB_NAMES  # help lines wrapped onto the next line are deeper
    assert "versioned benchmark suites: run, regression gate, leaderboard" in out


def test_one_tree_one_module_per_verb():
    """Every verb is ``watchdog.cli.<verb>`` (add_parser + run) and its parser dispatches to it."""
    import argparse
    import importlib

    from watchdog.cli.app import VERBS, build_parser

    assert tuple(v.__name__ for v in VERBS) == tuple(f"watchdog.cli.{n}" for n in VERB_NAMES)
    tree = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert tuple(tree.choices) == VERB_NAMES
    for name, parser in tree.choices.items():
        module = importlib.import_module(f"watchdog.cli.{name}")
        assert callable(module.add_parser) and callable(module.run)
        nested = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        leaves = list(nested[0].choices.values()) if nested else [parser]
        for leaf in leaves:  # suite's and policy's verbs too
            assert leaf.get_default("func") is module.run, leaf.prog


@pytest.mark.parametrize(
    "argv, line",
    [  # as before the one tree: the verbs that parsed their own argv report these themselves
        (["suite", "list", "x"], "watchdog suite: error: unrecognized arguments: x"),
        (["report", "--results", "r", "x"], "watchdog report: error: unrecognized arguments: x"),
        (["policy", "eval", "--policy", "p", "x"], "watchdog policy: error: unrecognized"),
        (["info", "p", "x"], "watchdog: error: unrecognized arguments: x (see 'watchdog --help')"),
    ],
)
def test_unrecognized_arguments_name_the_parser_they_did(capsys, argv, line):
    assert _usage_error(argv) == 2
    assert _one_line(capsys.readouterr().err).startswith(line)


def test_a_separator_after_convert_or_track_is_ignored(capsys, tmp_path):
    # without the rule argparse would take every later token as a positional (exit 2)
    code, _, err = _run(capsys, "track", "--", "--video", tmp_path / "v.mp4")
    assert code == 1 and _one_line(err) == "watchdog: error: --video needs --task"
    code, _, err = _run(capsys, "convert", "--", "--to", "native", tmp_path / "a", tmp_path / "b")
    assert code == 1 and "a: no such dataset file or directory" in _one_line(err)


# ----------------------------------------------------------------------------- bands (issue 16)
def test_calibrate_band_persist_round_trip(capsys, toy_dir, model_dir, tmp_path):
    """--band/--persist/--persist-window land in calibration.json; evaluate decides with them."""
    from watchdog.calibration.conformal import ConformalCalibrator
    from watchdog.detectors.fusion import out_of_fold_scores
    from watchdog.detectors.registry import load_detector
    from watchdog.evaluation.metrics import episode_metrics
    from watchdog.formats import load_episodes

    m = tmp_path / "tpc"
    shutil.copytree(model_dir, m)
    argv = ["calibrate", "--model", m, "--data", toy_dir, "--alpha", "0.2", "--band", "progress"]
    code, out, err = _run(capsys, *argv, "--persist", "2", "--persist-window", "3")
    assert code == 0, err
    assert "band=progress persist=2 of 3" in out and "out-of-fold" in out
    rec = json.loads((m / "calibration.json").read_text())
    assert (rec["band"], rec["persist"], rec["persist_window"]) == ("progress", 2, 3)
    train, calib, test = (load_episodes(toy_dir, s) for s in ("train", "calib", "test"))
    assert rec["fps"] == calib[0].fps and rec["n"] == len(calib)
    assert rec["n_reference"] == len(train) and "out-of-fold" in rec["reference"]
    # the band is the training split's out-of-fold scores, refitted here independently
    det = load_detector(m)
    ref = out_of_fold_scores(det, train, 3)
    expect = ConformalCalibrator(0.2, band="progress", persist=2, persist_window=3).fit(
        [det.score(ep) for ep in calib], ref, calib[0].fps
    )
    assert rec["threshold"] == pytest.approx(expect.threshold_, rel=1e-12)
    np.testing.assert_allclose(rec["band_location"], expect.band_location_, rtol=1e-12)

    js, sc = tmp_path / "r.json", tmp_path / "s.npz"
    code, out, err = _run(
        capsys, "evaluate", "--model", m, "--data", toy_dir, "--json", js, "--scores", sc
    )
    assert code == 0, err
    assert "| tpc [progress, 2/3] |" in out
    ev = json.loads(js.read_text())
    assert (ev["band"], ev["persist"], ev["persist_window"]) == ("progress", 2, 3)
    scores = [det.score(ep) for ep in test]
    first = [expect.first_alarm(s, ep.fps) for s, ep in zip(scores, test, strict=True)]
    block = episode_metrics([ep.onset_step for ep in test], first, [ep.fps for ep in test])
    for key in ("detection_rate", "early_alarm_rate", "nominal_false_alarm_rate"):
        assert ev["episode"][key] == pytest.approx(block[key]), key
    alarms = np.concatenate([expect.decide(s, ep.fps) for s, ep in zip(scores, test, strict=True)])
    z = np.load(sc)
    np.testing.assert_array_equal(z["alarm"], alarms)
    # the rule differs from score > η somewhere, so the comparison above can fail
    assert not np.array_equal(alarms, z["score"] > rec["threshold"])


@pytest.mark.parametrize(
    "extra, code, needle",
    [
        (["--band", "wide"], 2, "argument --band: invalid choice: 'wide'"),
        (["--persist", "0"], 2, "argument --persist: expected an integer >= 1"),
        (["--folds", "1"], 2, "argument --folds: expected an integer >= 2"),
        (
            ["--persist", "3", "--persist-window", "2"],
            1,
            "persist_window must be an integer >= persist (3)",
        ),
        (
            ["--band", "progress", "--reference-data", "{d}/calib.h5"],
            1,
            "the reference episodes include calibration episodes",
        ),
    ],
)
def test_calibrate_bad_band_values_one_line(capsys, toy_dir, model_dir, extra, code, needle):
    """A bad band, persistence or reference is refused in one line; calibration.json is kept."""
    before = (model_dir / "calibration.json").read_text()
    argv = [
        "calibrate",
        "--model",
        model_dir,
        "--data",
        toy_dir,
        *(a.format(d=toy_dir) for a in extra),
    ]
    if code == 2:
        assert _usage_error(argv) == 2
        line = _one_line(capsys.readouterr().err)
    else:
        got, _, err = _run(capsys, *argv)
        assert got == 1
        line = _one_line(err)
    assert needle in line, line
    assert (model_dir / "calibration.json").read_text() == before


def test_building_the_tree_stays_light():
    """The whole tree is built on every call: no verb's parser may import MuJoCo or torch
    (policy's --kind choices are read from sim_tasks only when that parser uses them)."""
    import subprocess
    import sys

    code = (
        "import sys; from watchdog.cli.app import build_parser, parse_args; build_parser();"
        "bad = [m for m in ('mujoco', 'sim_tasks', 'torch', 'failure_injectors') if m in sys.modules];"
        "a = parse_args(['policy', 'train', '--task', 't', '--data', 'd', '--out', 'o', '--kind', 'flow']);"
        "print(bad, a.kind, 'mujoco' in sys.modules)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.split() == ["[]", "flow", "True"], r.stdout + r.stderr


def test_policy_kind_choices(capsys):
    from sim_tasks.policies import KINDS

    assert _usage_error(["policy", "train", "--kind", "cnn"]) == 2
    choices = ", ".join(map(repr, KINDS))
    assert f"argument --kind: invalid choice: 'cnn' (choose from {choices})" in _one_line(
        capsys.readouterr().err
    )
    with pytest.raises(SystemExit):
        main(["policy", "train", "--help"])
    assert "--kind {" + ",".join(KINDS) + "}" in capsys.readouterr().out
