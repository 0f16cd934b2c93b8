"""watchdog suite (issue 20): pinned digests, bootstrap intervals, the paired regression gate,
entry-point detectors, the leaderboard and the pytest helpers.

The statistics are tested on small synthetic tables; the suite machinery on one tiny
simulated suite (conveyor sorting, 26 episodes), generated once per module.
"""

from __future__ import annotations

import json
import re
import shutil
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from failure_injectors.generate import generate_dataset
from watchdog.cli import app as cli
from watchdog.detectors.registry import detector_names, make_detector
from watchdog.detectors.tpc import TPC
from watchdog.evaluation.metrics import average_precision, episode_metrics, evaluate_scores, max_mcc
from watchdog.evaluation.suite import (
    DigestMismatchError,
    gate,
    list_suites,
    load_results,
    load_suite,
    run_suite,
    write_digests,
)
from watchdog.evaluation.suite.bootstrap import (
    BootstrapSpec,
    EpisodeTable,
    metric_reps,
    percentile_interval,
    resample_counts,
)
from watchdog.evaluation.suite.definition import read_digests
from watchdog.evaluation.suite.gate import paired_deltas
from watchdog.evaluation.suite.leaderboard import best_marks, markdown, write_leaderboard
from watchdog.testing import (
    assert_detector_not_worse,
    assert_no_regression,
    assert_not_worse_than,
)

PLUGIN = Path(__file__).parent / "data" / "plugin_pkg"
REGRESSION_LINE = re.compile(
    r"^(watchdog: )?regression: \S+ on conveyor_sorting \S+: [\w -]+ \d\.\d{3} -> \d\.\d{3} "
    r"\(change [-+]\d\.\d{3}, paired 95% interval \[[-+]\d\.\d{3}, [-+]\d\.\d{3}\], B=\d+, "
    r"seed \d+\)$"
)

TINY = {
    "schema": "robot-watchdog/suite",
    "schema_version": 1,
    "name": "tiny",
    "description": "test suite",
    "alpha": 0.2,
    "band": "max",
    "persist": 1,
    "model_seed": 0,
    "bootstrap": {"B": 200, "seed": 0, "level": 0.95},
    "detectors": ["tpc"],
    "tasks": [
        {
            "task": "conveyor_sorting",
            "embodiment": "mocap-gripper",
            "seed": 3,
            "train": 8,
            "calib": 10,
            "test_per_mode": 2,
            "failures": ["drop", "wrong_bin"],
            "benign": ["lighting"],
            "video": False,
        }
    ],
}


@pytest.fixture
def plugin(monkeypatch: pytest.MonkeyPatch) -> None:
    """The separate test package on sys.path, so importlib.metadata discovers its entry point."""
    monkeypatch.syspath_prepend(str(PLUGIN))
    yield
    sys.modules.pop("watchdog_demo_plugin", None)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(suite file with committed digests, a directory holding its generated data)."""
    root = tmp_path_factory.mktemp("tiny")
    f = root / "suites" / "tiny.json"
    f.parent.mkdir()
    f.write_text(json.dumps(TINY))
    write_digests(load_suite(f), root / "gen", generate=generate_dataset)
    return f, root / "gen"


class ShuffledTPC(TPC):
    """A deliberately weakened TPC: its scores shuffled in time (seeded, so deterministic)."""

    def _score(self, episode):
        return np.random.default_rng(0).permutation(super()._score(episode))


def _out(tiny: tuple[Path, Path], tmp_path: Path, name: str) -> Path:
    """A run directory that reuses the generated data (generation resumes: nothing to do)."""
    out = tmp_path / name
    shutil.copytree(tiny[1] / "data", out / "data")
    return out


# ----------------------------------------------------------------------------- definitions
def test_shipped_suites_pin_definition_and_digests() -> None:
    suites = {s.name: s for s in list_suites()}
    assert {"v1", "v1-ci"} <= set(suites)
    v1 = suites["v1"]
    assert v1.alpha == 0.1 and {t.task for t in v1.tasks} == {"table_setting", "conveyor_sorting"}
    assert all((t.train, t.calib, t.test_per_mode) == (60, 40, 6) for t in v1.tasks)
    ci = suites["v1-ci"]
    pinned = read_digests(ci)  # written for this very definition
    for t in ci.tasks:
        n_modes = 1 + len(t.benign or ()) + len(t.failures or ())
        assert len(pinned[t.task]["test"]) == t.test_per_mode * n_modes
        assert len(pinned[t.task]["train"]) == t.train
        assert all(re.fullmatch(r"[0-9a-f]{64}", h) for h in pinned[t.task]["calib"].values())


def test_cli_list_and_unknown_suite(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert cli.main(["suite", "list"]) == 0
    out = capsys.readouterr().out
    names = [line.split(":")[0] for line in out.splitlines() if not line.startswith(" ")]
    assert names == ["v1-ci", "v1"] and "train 60, calib 40, test 6 per mode" in out
    assert cli.main(["suite", "run", "v9", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["watchdog: error: unknown suite 'v9'; known: v1-ci, v1"]


def test_bad_suite_file_is_one_line(tmp_path: Path) -> None:
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(TINY | {"alpha": 1.5}))
    with pytest.raises(Exception, match=r"bad\.json: 'alpha' must be in \(0, 1\)") as e:
        load_suite(f)
    assert "\n" not in str(e.value)


def test_changed_definition_refuses_old_digests(tiny: tuple[Path, Path], tmp_path: Path) -> None:
    f = tmp_path / "tiny.json"
    f.write_text(json.dumps(TINY | {"alpha": 0.25}))
    shutil.copy(tiny[0].with_name("tiny.digests.json"), tmp_path)
    with pytest.raises(Exception, match="written for another definition of suite tiny"):
        read_digests(load_suite(f))


# ----------------------------------------------------------------------------- digests
def test_tampered_episode_is_refused_naming_split_and_episode(
    tiny: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = _out(tiny, tmp_path, "run")
    with h5py.File(out / "data" / "conveyor_sorting" / "test.h5", "r+") as h:
        d = h["episodes/000003/positions"]
        d[5, 0, 0] = d[5, 0, 0] + 1e-3  # one coordinate of one step of one episode
    with pytest.raises(DigestMismatchError) as e:
        run_suite(load_suite(tiny[0]), out, generate=generate_dataset)
    msg = str(e.value)
    assert "\n" not in msg
    assert "conveyor_sorting test split" in msg and "index 3" in msg
    assert re.search(r"episode 'test-0003-\w+'", msg)
    assert not (out / "results.json").exists()  # nothing was scored
    # the CLI: exit 1, one line on stderr, no traceback
    assert cli.main(["suite", "run", str(tiny[0]), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        len(err) == 1 and err[0].startswith("watchdog: error: suite tiny:") and "index 3" in err[0]
    )


# ----------------------------------------------------------------------------- bootstrap
def _toy_table(rng: np.random.Generator, n_fail: int, n_nom: int, T: int = 12) -> EpisodeTable:
    onsets = np.r_[rng.integers(0, T - 2, n_fail), np.full(n_nom, -1)]
    labels = np.concatenate([np.arange(T) >= o if o >= 0 else np.zeros(T, bool) for o in onsets])
    return EpisodeTable(
        modes=tuple(["drop"] * n_fail + ["nominal"] * n_nom),
        failures=tuple(["drop"] * n_fail + ["nominal"] * n_nom),
        benign=tuple(() for _ in onsets),
        onsets=onsets.astype(np.int64),
        offsets=np.arange(len(onsets) + 1, dtype=np.int64) * T,
        labels=labels,
    )


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_fail=st.integers(1, 5), n_nom=st.integers(1, 5))
def test_weighted_resample_equals_materialised_resample(seed: int, n_fail: int, n_nom: int) -> None:
    """A resample's metrics equal metrics.py's on the data set with the episodes duplicated."""
    rng = np.random.default_rng(seed)
    table = _toy_table(rng, n_fail, n_nom)
    s = np.round(rng.normal(size=table.labels.size) + table.labels, 1)  # ties on purpose
    fa = np.where(rng.random(table.n) < 0.6, rng.integers(0, 12, table.n), -1)
    counts = resample_counts(table.modes, BootstrapSpec(B=20, seed=seed % 1000), "t")
    got = metric_reps(table, s, fa, counts)["overall"]
    for b in range(counts.shape[0]):
        eps = np.repeat(np.arange(table.n), counts[b])
        ys = np.concatenate([table.labels[table.offsets[i] : table.offsets[i + 1]] for i in eps])
        ss = np.concatenate([s[table.offsets[i] : table.offsets[i + 1]] for i in eps])
        want_ep = episode_metrics(
            [None if table.onsets[i] < 0 else int(table.onsets[i]) for i in eps],
            [None if fa[i] < 0 else int(fa[i]) for i in eps],
            [10.0] * eps.size,
        )
        np.testing.assert_allclose(got["aupr"][b], average_precision(ys, ss), rtol=1e-12)
        np.testing.assert_allclose(got["max_mcc"][b], max_mcc(ys, ss), rtol=1e-12, atol=1e-12)
        for k in ("detection_rate", "false_alarm_rate"):
            np.testing.assert_allclose(got[k][b], want_ep[k], rtol=1e-12)


def test_resamples_are_stratified_and_seeded() -> None:
    modes = ["a"] * 3 + ["b"] * 5
    c = resample_counts(modes, BootstrapSpec(B=50, seed=1), "task")
    assert (c[:, :3].sum(axis=1) == 3).all() and (c[:, 3:].sum(axis=1) == 5).all()
    assert np.array_equal(c, resample_counts(modes, BootstrapSpec(B=50, seed=1), "task"))
    assert not np.array_equal(c, resample_counts(modes, BootstrapSpec(B=50, seed=2), "task"))


def _detection_table(detected: np.ndarray) -> tuple[EpisodeTable, np.ndarray, np.ndarray]:
    n = detected.size
    table = EpisodeTable(
        modes=("drop",) * n,
        failures=("drop",) * n,
        benign=((),) * n,
        onsets=np.full(n, 2, np.int64),
        offsets=np.arange(n + 1, dtype=np.int64) * 4,
        labels=np.tile(np.arange(4) >= 2, n),
    )
    return table, np.zeros(4 * n), np.where(detected, 3, -1).astype(np.int64)


def test_interval_matches_scipy_bootstrap() -> None:
    """Detection rate = mean of per-episode outcomes: our interval vs scipy.stats.bootstrap."""
    from scipy.stats import bootstrap

    detected = np.random.default_rng(0).random(40) < 0.65
    table, s, fa = _detection_table(detected)
    spec = BootstrapSpec(B=20000, seed=3)
    reps = metric_reps(table, s, fa, resample_counts(table.modes, spec, "t"))
    ours = percentile_interval(reps["overall"]["detection_rate"], 0.95)
    ref = bootstrap(
        (detected.astype(float),),
        np.mean,
        n_resamples=20000,
        method="percentile",
        confidence_level=0.95,
        random_state=np.random.default_rng(4),
    ).confidence_interval
    assert ours is not None
    assert abs(ours[0] - ref.low) <= 0.026 and abs(ours[1] - ref.high) <= 0.026


def test_interval_coverage() -> None:
    """95 % intervals of a detection rate cover the true rate in about 95 % of data sets."""
    rng = np.random.default_rng(5)
    p, hits, trials = 0.7, 0, 200
    for k in range(trials):
        table, s, fa = _detection_table(rng.random(50) < p)
        reps = metric_reps(
            table, s, fa, resample_counts(table.modes, BootstrapSpec(B=300, seed=k), "t")
        )
        lo, hi = percentile_interval(reps["overall"]["detection_rate"], 0.95)
        hits += lo <= p <= hi
    assert 0.88 <= hits / trials <= 0.99


def _paired_flag(table, s_old, s_new, spec) -> tuple[float, float]:
    counts = resample_counts(table.modes, spec, "t")
    fa = np.full(table.n, -1)
    a = metric_reps(table, s_old, fa, counts)["overall"]["aupr"]
    b = metric_reps(table, s_new, fa, counts)["overall"]["aupr"]
    return percentile_interval(b - a, spec.level)


def test_paired_bootstrap_detects_degradation_not_null() -> None:
    rng = np.random.default_rng(7)
    flagged_real = flagged_null = 0
    for k in range(30):
        table = _toy_table(rng, 12, 12)
        signal = table.labels * 1.5 + rng.normal(size=table.labels.size)
        spec = BootstrapSpec(B=300, seed=k)
        # a real degradation: the same detector with its signal halved (noisier ranking)
        _, hi = _paired_flag(table, signal, signal * 0.5 + rng.normal(size=signal.size), spec)
        flagged_real += hi < 0
        # a null change: another noise draw of the same detector quality
        other = table.labels * 1.5 + rng.normal(size=table.labels.size)
        _lo, hi = _paired_flag(table, signal, other, spec)
        flagged_null += hi < 0
        # a monotone transform changes no ranking: exactly zero change
        assert _paired_flag(table, signal, 3 * signal + 1, spec) == (0.0, 0.0)
    assert flagged_real >= 27
    assert flagged_null <= 3


# ----------------------------------------------------------------------------- suite runs
def test_suite_run_point_values_match_evaluate_scores(
    tiny: tuple[Path, Path], tmp_path: Path
) -> None:
    out = _out(tiny, tmp_path, "run")
    res = run_suite(load_suite(tiny[0]), out, generate=generate_dataset)
    run = load_results(out)
    from watchdog.formats import load_episodes

    test = load_episodes(out / "data" / "conveyor_sorting", "test")
    rec = res["tasks"]["conveyor_sorting"]["detectors"]["tpc"]
    offs = run.table("conveyor_sorting").offsets
    s = run.scores("conveyor_sorting", "tpc")
    scores = [s[offs[i] : offs[i + 1]] for i in range(len(test))]
    want = evaluate_scores(test, scores, rec["threshold"])
    m = rec["metrics"]
    assert m["overall"]["aupr"]["value"] == pytest.approx(want["step"]["aupr"], rel=1e-12)
    assert m["overall"]["max_mcc"]["value"] == pytest.approx(want["step"]["max_mcc"], rel=1e-12)
    for mode, block in want["per_failure"].items():
        got = m[f"failure:{mode}"]
        assert got["aupr"]["value"] == pytest.approx(block["step"]["aupr"], rel=1e-12)
        assert got["detection_rate"]["value"] == pytest.approx(block["episode"]["detection_rate"])
    for key in ("detection_rate", "false_alarm_rate"):
        assert m["overall"][key]["value"] == pytest.approx(want["episode"][key])
    assert m["benign:lighting"]["aupr"]["value"] is None  # no positives: undefined
    for group in m.values():
        for v in group.values():
            if v["value"] is not None and v["lo"] is not None:
                assert v["lo"] - 1e-12 <= v["value"] <= v["hi"] + 1e-12 or v["lo"] <= v["hi"]
    assert run.results["bootstrap"]["B"] == 200 and run.results["machine"]["cpus"] >= 1


def test_entry_point_detector_runs_in_suite(
    plugin: None, tiny: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert "demo-speed" in detector_names()
    det = make_detector("demo-speed")
    assert type(det).__module__ == "watchdog_demo_plugin"
    out = _out(tiny, tmp_path, "run")
    code = cli.main(
        ["suite", "run", str(tiny[0]), "--out", str(out), "--detectors", "tpc,demo-speed"]
    )
    assert code == 0, capsys.readouterr().err
    run = load_results(out)
    assert run.detectors("conveyor_sorting") == ["tpc", "demo-speed"]
    assert run.metrics("conveyor_sorting", "demo-speed")["overall"]["aupr"]["value"] > 0
    assert (out / "leaderboard.md").is_file() and (out / "leaderboard.html").is_file()
    assert (
        cli.main(["suite", "report", str(out / "results.json"), "--out", str(tmp_path / "b")]) == 0
    )
    assert "| demo-speed |" in (tmp_path / "b" / "leaderboard.md").read_text()


def test_weakened_detector_fails_gate_and_itself_passes(
    tiny: tuple[Path, Path], tmp_path: Path
) -> None:
    suite = load_suite(tiny[0])
    run_suite(suite, _out(tiny, tmp_path, "base"), ["tpc"], generate=generate_dataset)
    run_suite(suite, _out(tiny, tmp_path, "same"), ["tpc"], generate=generate_dataset)
    run_suite(
        suite, _out(tiny, tmp_path, "weak"), [("tpc", ShuffledTPC())], generate=generate_dataset
    )
    base, same, worse = (load_results(tmp_path / n) for n in ("base", "same", "weak"))
    assert np.array_equal(  # determinism: same seed, identical scores
        base.scores("conveyor_sorting", "tpc"), same.scores("conveyor_sorting", "tpc")
    )
    assert gate(base, same) == []
    assert_no_regression(same, base)
    bad = gate(base, worse)
    assert bad and all(c.detector == "tpc" for c in bad)
    assert any(c.metric == "aupr" and c.group == "overall" for c in bad)
    for c in bad:
        assert REGRESSION_LINE.match(f"regression: {c.message()}"), c.message()
        assert c.hi < 0 if c.metric != "false_alarm_rate" else c.lo > 0
    with pytest.raises(AssertionError, match=r"regression: tpc on conveyor_sorting overall: AUPR"):
        assert_no_regression(worse, base)
    with pytest.raises(AssertionError, match="regression: tpc on"):
        assert_detector_not_worse(
            ShuffledTPC(), base, _out(tiny, tmp_path, "weak2"), suite=suite, label="tpc"
        )
    assert_detector_not_worse("tpc", base, _out(tiny, tmp_path, "again"), suite=suite)


def test_cli_gate_exits_nonzero_on_a_silently_degraded_detector(
    tiny: tuple[Path, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from watchdog.detectors import tpc

    base = _out(tiny, tmp_path, "base")
    assert cli.main(["suite", "run", str(tiny[0]), "--out", str(base)]) == 0
    again = _out(tiny, tmp_path, "again")
    args = ["suite", "run", str(tiny[0]), "--baseline", str(base / "results.json")]
    assert cli.main([*args, "--out", str(again)]) == 0
    assert "gate: passed" in capsys.readouterr().out
    score = tpc.TPC._score

    def degraded(self, episode):  # a "refactor" that shuffles the scores in time
        return np.random.default_rng(0).permutation(score(self, episode))

    monkeypatch.setattr(tpc.TPC, "_score", degraded)
    code = cli.main([*args, "--out", str(_out(tiny, tmp_path, "new"))])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3
    assert err and all(REGRESSION_LINE.match(line) for line in err), err
    assert any("tpc on conveyor_sorting overall: AUPR" in line for line in err)


def test_baseline_on_other_episodes_is_refused(tiny: tuple[Path, Path], tmp_path: Path) -> None:
    out = _out(tiny, tmp_path, "run")
    run_suite(load_suite(tiny[0]), out, generate=generate_dataset)
    res = json.loads((out / "results.json").read_text())
    res["tasks"]["conveyor_sorting"]["episodes"][2]["sha256"] = "0" * 64
    other = tmp_path / "other"
    other.mkdir()
    (other / "results.json").write_text(json.dumps(res))
    shutil.copy(out / "scores.npz", other)
    with pytest.raises(
        Exception, match=r"test episodes differ from this run's \(first: 'test-0002"
    ):
        gate(load_results(other), load_results(out))


# ----------------------------------------------------------------------------- leaderboard
def test_leaderboard_marks_best_only_where_separated(
    plugin: None, tiny: tuple[Path, Path], tmp_path: Path
) -> None:
    from watchdog_demo_plugin import SpeedDetector

    out = _out(tiny, tmp_path, "run")
    dets = ["tpc", "demo-speed", ("twin", SpeedDetector()), ("noisy", ShuffledTPC())]
    run_suite(load_suite(tiny[0]), out, dets, generate=generate_dataset)
    run = load_results(out)
    md_path, html_path = write_leaderboard(run, tmp_path / "board")
    md = md_path.read_text()
    assert "| detector |" in md and "[" in md and "B = 200" in md
    assert "<table>" in html_path.read_text()
    cols = [("conveyor_sorting", "overall", m) for m in ("aupr", "max_mcc")]
    marks = best_marks(run, cols)
    for col, best in marks.items():
        vals = {
            d: run.metrics("conveyor_sorting", d)["overall"][col[2]]["value"]
            for d in run.detectors("conveyor_sorting")
        }
        ranked = sorted(vals, key=lambda d: -vals[d])
        top, runner = ranked[0], ranked[1]
        if vals[top] == vals[runner]:  # demo-speed and its twin tie: never separated
            assert best is None
            continue
        _, _, lo, _ = paired_deltas(
            run, runner, run, top, "conveyor_sorting", BootstrapSpec(B=200)
        )["overall"][col[2]]
        assert (best == top) == (lo > 0)
    # demo-speed == twin exactly, so neither is ever marked
    assert "**" not in "".join(
        line for line in markdown(run).splitlines() if line.startswith(("| demo-speed", "| twin"))
    )
    assert_not_worse_than(run, "tpc", "noisy")
    with pytest.raises(AssertionError, match="noisy is worse than tpc on conveyor_sorting"):
        assert_not_worse_than(run, "noisy", "tpc")
