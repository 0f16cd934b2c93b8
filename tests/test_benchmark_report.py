"""Benchmark files, floors, the HTML report in headless Chromium, and monitor == batch."""

import csv
import io
import json
import shutil
import subprocess

import numpy as np
import pytest
from conftest import write_toy_splits

from watchdog.benchmark import run_benchmark
from watchdog.cli import main
from watchdog.online import OnlineMonitor
from watchdog.pipeline import calibrate
from watchdog.registry import make_detector
from watchdog.report import build_report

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
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)
    assert img.shape[0] > 100 and img[..., :3].std() > 0.05  # not blank


def test_monitor_equals_batch(toy_dir):
    from watchdog.dataset import load_episodes

    train, calib, test = (load_episodes(toy_dir, s) for s in ("train", "calib", "test"))
    det = make_detector("tpc").fit(train)
    cal = calibrate(det, calib, 0.1)
    mon = OnlineMonitor(det, cal)
    for ep in test[-3:]:
        log = mon.run(ep)
        np.testing.assert_allclose(log.scores, det.score(ep), rtol=1e-9, atol=1e-9)
        assert log.first_alarm == cal.first_alarm(det.score(ep))
