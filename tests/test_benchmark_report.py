"""Benchmark files, floors, the HTML report in headless Chromium, and monitor == batch."""

import csv
import io
import itertools
import json
import shutil
import subprocess
import warnings
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import write_toy_splits
from hypothesis import given, settings
from hypothesis import strategies as st

from watchdog.cli import main
from watchdog.detectors.registry import make_detector
from watchdog.evaluation.benchmark import run_benchmark
from watchdog.evaluation.pipeline import calibrate
from watchdog.evaluation.report import build_report
from watchdog.online.monitor import OnlineMonitor

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@pytest.fixture(scope="module")
def toy_dir(tmp_path_factory):
    return write_toy_splits(
        tmp_path_factory.mktemp("toy_bench"), 50, 10, seed=21, n_train=20, n_calib=22
    )


@pytest.fixture(scope="module")
def bench(toy_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_out")
    results = run_benchmark(
        "toy_pick_place",
        out,
        ["tpc", "ap-rms"],
        data=toy_dir,
        alpha=0.1,
        seed=3,
        train_sizes=[5, 10],
        draws=2,
    )
    return out, results


def test_benchmark_files(bench):
    out, _ = bench
    for f in (
        "results.json",
        "results.csv",
        "results.md",
        "pr_curves.png",
        "metrics_bars.png",
        "few_shot.png",
        "episode_outcomes.png",
    ):
        assert (out / f).is_file(), f
    on_disk = json.loads((out / "results.json").read_text())
    assert (
        on_disk["seed"] == 3 and on_disk["sizes"]["train"] == 20 and on_disk["sizes"]["calib"] == 22
    )
    assert [r["detector"] for r in on_disk["results"]] == ["tpc", "ap-rms"]
    assert (
        set(on_disk["few_shot"]["tpc"]) == {"5", "10"} and len(on_disk["few_shot"]["tpc"]["5"]) == 2
    )
    md = (out / "results.md").read_text()
    assert "| tpc |" in md and "misplacement / ap-rms" in md
    header = next(ln for ln in md.splitlines() if ln.startswith("| detector |"))
    assert "| det. | early | FAR | FAR nom. | FAR benign | delay s |" in header
    assert "- **early**: failure episodes whose first alarm precedes the onset" in md
    for f in ("calibration_maxima.png", "alpha_sweep.png"):
        assert (out / f).is_file(), f


def test_csv_rows_agree_with_json(bench):
    out, results = bench
    rows = list(csv.DictReader(io.StringIO((out / "results.csv").read_text())))
    keys = ("early_alarm_rate", "nominal_false_alarm_rate", "false_alarm_rate", "n_benign")
    for rec in results["results"]:
        blocks = {("overall", "all"): rec}
        blocks |= {("failure", m): b for m, b in rec["per_failure"].items()}
        for (group, mode), block in blocks.items():
            (row,) = [
                r
                for r in rows
                if (r["detector"], r["group"], r["mode"]) == (rec["detector"], group, mode)
            ]
            for k in keys:
                v = block["episode"][k]
                assert (row[k] == "") if v is None else float(row[k]) == pytest.approx(v), k
    assert len(list((out / "traces").glob("*.png"))) >= 2
    assert (out / "scores" / "tpc.npz").is_file()


def test_floors_exit_nonzero(toy_dir, tmp_path, capsys):
    argv = [
        "benchmark",
        "--task",
        "toy_pick_place",
        "--data",
        str(toy_dir),
        "--detectors",
        "tpc",
        "--out",
        str(tmp_path),
        "--alpha",
        "0.1",
    ]
    assert main([*argv, "--min-aupr", "0.0"]) == 0
    assert main([*argv, "--min-aupr", "1.01"]) == 3
    err = capsys.readouterr().err
    assert "below floor: tpc AUPR" in err


def test_report_renders_in_chromium(bench, tmp_path):
    out, _ = bench
    html = build_report(out)
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.fail("chromium is not installed (scripts/setup.sh installs Debian's chromium)")
    shot = tmp_path / "shot.png"
    base = [
        chromium,
        *CHROMIUM_FLAGS,
        f"--user-data-dir={tmp_path / 'profile'}",
        "--window-size=1200,2000",
    ]
    subprocess.run(
        [*base, f"--screenshot={shot}", html.as_uri()], check=True, capture_output=True, timeout=120
    )
    dom = subprocess.run(
        [*base, "--virtual-time-budget=5000", "--dump-dom", html.as_uri()],
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout
    assert 'data-broken-images="0"' in dom, dom[-500:]
    n_img = int(dom.split('data-images="')[1].split('"')[0])
    assert n_img >= 4
    assert dom.count("<table") >= 2
    assert "<th>early</th><th>FAR</th><th>FAR nom.</th><th>FAR benign</th>" in dom
    assert "<dt>FAR benign</dt>" in dom  # the column legend
    assert "episode_outcomes.png" in dom
    # issue 16: the calibration-maximum diagnostic next to the traces, and the α sweep
    assert n_img >= 6
    traces_at = dom.index("Score vs time")
    assert dom.index("calibration_maxima.png") > traces_at
    assert dom.index("calibration_maxima.png") < dom.index("traces/")
    assert "alpha_sweep.png" in dom and "<th>band</th><th>k</th>" in dom
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)
    assert img.shape[0] > 100 and img[..., :3].std() > 0.05  # not blank


def test_report_is_built_from_results_json(bench, tmp_path):
    """The page's tables are results.json's records: a results.md that disagrees with them
    (edited, stale or deleted) changes nothing, and an edited record shows on the page."""
    import html as html_lib
    import re

    out, results = bench
    d = tmp_path / "copy"
    shutil.copytree(out, d)
    page = build_report(d).read_text()
    md = (d / "results.md").read_text()
    # the page has the sections of results.md, in its order
    headings = [html_lib.unescape(h) for h in re.findall(r"<h2>(.*?)</h2>", page)]
    assert headings[:4] == [ln[3:] for ln in md.splitlines() if ln.startswith("## ")]
    rec = results["results"][0]
    assert f"<td>{rec['detector']}</td><td>{rec['step']['aupr']:.3f}</td>" in page
    (d / "results.md").write_text("## Stale\n\n| detector | AUPR |\n|---|---|\n| tpc | 0.999 |\n")
    assert build_report(d).read_text() == page
    (d / "results.md").unlink()
    assert build_report(d).read_text() == page
    edited = json.loads((d / "results.json").read_text())
    edited["results"][0]["step"]["aupr"] = 0.4242
    (d / "results.json").write_text(json.dumps(edited))
    assert f"<td>{rec['detector']}</td><td>0.424</td>" in build_report(d).read_text()


def test_monitor_equals_batch(toy_dir):
    from watchdog.formats import load_episodes

    train, calib, test = (load_episodes(toy_dir, s) for s in ("train", "calib", "test"))
    det = make_detector("tpc").fit(train)
    cal = calibrate(det, calib, 0.1)
    mon = OnlineMonitor(det, cal)
    for ep in test[-3:]:
        log = mon.run(ep)
        np.testing.assert_allclose(log.scores, det.score(ep), rtol=1e-9, atol=1e-9)
        assert log.first_alarm == cal.first_alarm(det.score(ep))


# ----------------------------------------------------------------------------- operating points
POINTS = [("max", 1), ("max", 3), ("progress", 1), ("progress", 3)]  # the default bands x k


def test_operating_point_rows(bench, toy_dir):
    """One row per detector x band x k, each equal to an independent recalibration."""
    from watchdog.calibration.conformal import ConformalCalibrator
    from watchdog.detectors.fusion import out_of_fold_scores
    from watchdog.detectors.registry import load_detector
    from watchdog.evaluation.metrics import episode_metrics
    from watchdog.evaluation.pipeline import read_calibration
    from watchdog.formats import load_episodes

    out, results = bench
    rows = results["operating_points"]
    got = [(r["detector"], r["band"], r["persist"]) for r in rows]
    assert got == [(d, b, k) for d in ("tpc", "ap-rms") for b, k in POINTS]
    assert [r["detector"] for r in results["results"]] == ["tpc", "ap-rms"]
    assert all((r["band"], r["persist"]) == ("max", 1) for r in results["results"])
    train, calib, test = (load_episodes(toy_dir, s) for s in ("train", "calib", "test"))
    det = load_detector(out / "models" / "tpc")
    s_cal, s_test = [det.score(e) for e in calib], [det.score(e) for e in test]
    ref = out_of_fold_scores(det, train, 3)
    onsets, fps = [e.onset_step for e in test], [e.fps for e in test]
    for r in rows[:4]:
        cal = ConformalCalibrator(0.1, band=r["band"], persist=r["persist"])
        cal.fit(s_cal, ref if r["band"] == "progress" else None, calib[0].fps)
        assert r["threshold"] == pytest.approx(cal.threshold_, rel=1e-12)
        block = episode_metrics(
            onsets, [cal.first_alarm(s, f) for s, f in zip(s_test, fps, strict=True)], fps
        )
        for key in ("detection_rate", "early_alarm_rate", "nominal_false_alarm_rate"):
            assert r["episode"][key] == pytest.approx(block[key]), (r["band"], r["persist"], key)
        if r["band"] == "progress":
            assert "out-of-fold" in r["reference"]
    # the saved calibrations carry each rule
    saved = read_calibration(out / "models" / "tpc" / "calibration-progress-k3.json")
    assert (saved.band, saved.persist) == ("progress", 3)
    assert saved.threshold_ == pytest.approx(rows[3]["threshold"])
    assert read_calibration(out / "models" / "tpc" / "calibration.json").band == "max"
    # the rules differ somewhere, or the per-row checks above could not tell them apart
    assert len({r["threshold"] for r in rows[:4]}) > 1
    md = (out / "results.md").read_text()
    assert "| detector | band | k | det. | early | FAR nom. | det. misplacement | delay s |" in md
    assert "| tpc | progress | 3 |" in md and "| ap-rms | max | 1 |" in md


def test_calibration_peaks_recorded(bench):
    """Every calibrated rule records where each calibration episode's maximum came from."""
    _, results = bench
    n = results["sizes"]["calib"]
    for det in ("tpc", "ap-rms"):
        by_point = results["calibration_peaks"][det]
        assert list(by_point) == [
            det,
            f"{det} [max, k=3]",
            f"{det} [progress, k=1]",
            f"{det} [progress, k=3]",
        ]
        for entry in by_point.values():
            eps = entry["episodes"]
            assert len(eps) == n and entry["threshold"] is not None
            values = np.array([e["value"] for e in eps])
            # η is one of the maxima; the ones at or above it are the ones that set it
            assert np.isclose(values, entry["threshold"]).any()
            assert [e["sets_threshold"] for e in eps] == list(values >= entry["threshold"])
            assert all(0 <= e["progress"] <= 1 and e["phase"] == "unknown" for e in eps)


def test_benchmark_bands_option(toy_dir, tmp_path, capsys):
    """--bands/--persist choose the rows; a bad rule is one line before any work."""
    argv = ["benchmark", "--task", "toy_pick_place", "--data", str(toy_dir), "--detectors", "tpc"]
    argv += ["--out", str(tmp_path / "o"), "--alpha", "0.1"]
    assert main([*argv, "--bands", "progress", "--persist", "2", "--folds", "2"]) == 0
    res = json.loads((tmp_path / "o" / "results.json").read_text())
    assert [(r["band"], r["persist"]) for r in res["operating_points"]] == [("progress", 2)]
    assert res["operating_points"][0]["reference"].endswith("(2 folds)")
    assert res["results"][0]["band"] == "progress"
    capsys.readouterr()
    assert main([*argv, "--persist", "1,4", "--persist-window", "3"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "persist_window must be an integer >= persist (4)" in err[0]
    with pytest.raises(SystemExit) as e:
        main([*argv, "--bands", "max,flat"])
    assert e.value.code == 2
    assert "argument --bands: expected comma-separated bands" in capsys.readouterr().err


def test_fusion_spec_in_benchmark(toy_dir, tmp_path):
    """A 'fuse:...' spec is a detector row; its progress band reuses the stored OOF traces."""
    res = run_benchmark(
        "toy_pick_place",
        tmp_path,
        ["fuse:tpc+ap-rms@sum"],
        data=toy_dir,
        alpha=0.1,
        bands=("progress",),
        persist=(1,),
    )
    (row,) = res["operating_points"]
    assert row["detector"] == "fuse:tpc+ap-rms@sum" and row["band"] == "progress"
    assert row["reference"].startswith("the fusion's stored out-of-fold traces")
    assert (tmp_path / "models" / "fuse-tpc+ap-rms@sum" / "member_1").is_dir()


# ----------------------------------------------------------------------------- α sweep
@st.composite
def _score_sets(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    n_cal, n_nom, n_fail = (
        draw(st.integers(5, 40)),
        draw(st.integers(3, 15)),
        draw(st.integers(0, 6)),
    )
    T = draw(st.integers(4, 25))
    eps, scores = [], []
    for i in range(n_nom + n_fail):
        onset = None if i < n_nom else int(rng.integers(0, T))
        s = rng.gamma(2.0, 1.0, T)
        if onset is not None:
            s[onset:] += rng.uniform(0, 4)
        eps.append(SimpleNamespace(onset_step=onset, fps=10.0, benign=(), failure="f"))
        scores.append(s)
    cal_scores = [rng.gamma(2.0, 1.0, T) for _ in range(n_cal)]
    return (
        cal_scores,
        eps,
        scores,
        draw(st.sampled_from(["max", "progress"])),
        draw(st.integers(1, 3)),
    )


@settings(max_examples=40, deadline=None)
@given(_score_sets())
def test_alpha_sweep_monotone_and_exact(data):
    """Nominal FAR is non-decreasing in α and each α's row equals a calibrator refitted at α."""
    from watchdog.calibration.conformal import ConformalCalibrator
    from watchdog.evaluation.metrics import episode_metrics
    from watchdog.evaluation.pipeline import ALPHA_GRID, alpha_sweep

    cal_scores, eps, scores, band, k = data
    rng = np.random.default_rng(0)
    ref = [rng.gamma(2.0, 1.0, len(cal_scores[0])) for _ in range(6)]
    fit = lambda a: ConformalCalibrator(a, band=band, persist=k).fit(cal_scores, ref)  # noqa: E731
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # small n at small α: η = +inf
        rows = alpha_sweep(fit(0.1), eps, scores, ALPHA_GRID)
        assert [r["alpha"] for r in rows] == sorted(ALPHA_GRID)
        far = [r["nominal_false_alarm_rate"] for r in rows]
        assert all(a <= b for a, b in itertools.pairwise(far)), far
        eta = [np.inf if r["threshold"] is None else r["threshold"] for r in rows]
        assert all(a >= b for a, b in itertools.pairwise(eta)), eta
        for r in rows[::3]:
            cal = fit(r["alpha"])
            assert (cal.threshold_ == np.inf and r["threshold"] is None) or np.isclose(
                cal.threshold_, r["threshold"], rtol=0, atol=0
            )
            first = [cal.first_alarm(s, 10.0) for s in scores]
            block = episode_metrics([e.onset_step for e in eps], first, [10.0] * len(eps))
            assert r["nominal_false_alarm_rate"] == block["nominal_false_alarm_rate"]
            assert r["detection_rate"] == block["detection_rate"] or (
                np.isnan(r["detection_rate"]) and np.isnan(block["detection_rate"])
            )


def test_alpha_sweep_recorded(bench):
    """The benchmark's sweep holds every detector and rule, on the α grid, with η monotone."""
    from watchdog.evaluation.pipeline import ALPHA_GRID

    _, results = bench
    sweep = results["alpha_sweep"]
    assert set(sweep) == {"tpc", "ap-rms"} and len(sweep["tpc"]) == len(POINTS)
    for rows in sweep["tpc"].values():
        assert [r["alpha"] for r in rows] == sorted(ALPHA_GRID)
        far = [r["nominal_false_alarm_rate"] for r in rows]
        assert far == sorted(far)
    at = next(r for r in sweep["tpc"]["tpc"] if r["alpha"] == 0.1)
    primary = results["results"][0]["episode"]
    assert at["detection_rate"] == pytest.approx(primary["detection_rate"])
    assert at["nominal_false_alarm_rate"] == pytest.approx(primary["nominal_false_alarm_rate"])
