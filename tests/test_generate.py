"""``watchdog generate``: splits, manifest, seeds, resampling, errors, resume, overwrite, executors.

Physics only and tiny counts (Ray startup alone takes seconds; the Ray cluster test, marked
slow, starts a head on loopback and renders).
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest

import failure_injectors as fi
import failure_injectors.generate as gen
from watchdog.cli import main
from watchdog.core.errors import ConfigError, UnknownNameError
from watchdog.io.dataset import load_split

TASK = "conveyor_sorting"  # the shorter episodes
FEEDER = gen.FEEDER_THREAD
SMALL = {"n_train": 2, "n_calib": 1, "n_test_per_mode": 1}


def _quiet(**kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # calib below 19: expected here
        return gen.generate_dataset(**kw)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "ds"
    summary = _quiet(task=TASK, out=out, seed=3, **SMALL)
    return out, summary


def _digests(out) -> dict[str, list[str]]:
    return {
        s: [e.digest() for e in load_split(out / f"{s}.h5")] for s in ("train", "calib", "test")
    }


def test_splits_and_manifest(small) -> None:
    out, summary = small
    modes = ["nominal", *fi.benign_modes(TASK), *fi.failure_modes(TASK)]
    assert summary["splits"] == {"train": 2, "calib": 1, "test": len(modes)}
    assert summary["modes"] == dict.fromkeys(modes, 1)
    assert summary["generated"] == summary["episodes"] == 3 + len(modes)
    for key in (
        "attempts",
        "resampled",
        "resample_rate",
        "resampling",
        "seconds",
        "episodes_per_s",
    ):
        assert key in summary
    train, test = load_split(out / "train.h5"), load_split(out / "test.h5")
    assert all(e.failure == "nominal" and not e.benign for e in train)
    assert [e.episode_id for e in test] == [f"test-{i:04d}-{m}" for i, m in enumerate(modes)]
    for e in test:
        mode = e.episode_id.split("-", 2)[2]
        assert e.failure == (mode if mode in fi.FAILURES else "nominal")
        assert e.benign == ((mode,) if mode in fi.BENIGN else ())
        assert e.meta["outcome"]["task_success"] is (mode not in fi.FAILURES)
        assert e.seed == gen.episode_seed(3, "test", mode, 0, e.meta["generation"]["rerolls"])
    man = json.loads((out / "manifest.json").read_text())
    assert [r["episode_id"] for r in man["episodes"] if r["split"] == "test"] == [
        e.episode_id for e in test
    ]
    row = next(r for r in man["episodes"] if r["mode"] == "drop")
    ep = next(e for e in test if e.failure == "drop")
    assert row["onset_step"] == ep.onset_step and row["sha256"] == ep.digest()
    assert row["seed"] == ep.seed and row["attempts"] >= 1 and row["benign"] == []
    assert man["resampling"]["per_mode"]["drop"]["episodes"] == 1
    assert not (out / ".work").exists()


def test_seeds_do_not_depend_on_other_modes(small, tmp_path) -> None:
    out, _ = small
    only = _quiet(task=TASK, out=tmp_path / "d", seed=3, n_train=1, n_calib=0, n_test_per_mode=1,
                  failures=["wrong_bin"], benign=[])  # fmt: skip
    assert only["modes"] == {"nominal": 1, "wrong_bin": 1}
    a = {e.failure: e.digest() for e in load_split(out / "test.h5")}
    b = {e.failure: e.digest() for e in load_split(tmp_path / "d" / "test.h5")}
    assert a["wrong_bin"] == b["wrong_bin"]
    assert (
        load_split(out / "train.h5")[0].digest()
        == load_split(tmp_path / "d" / "train.h5")[0].digest()
    )


def test_resampling_is_reported(tmp_path) -> None:
    # drop points at most 12 cm beside the bin's centre often still land in it: resampled
    s = _quiet(task=TASK, out=tmp_path / "r", seed=0, n_train=1, n_calib=0,
               n_test_per_mode=3, failures=["misplacement"], benign=[],
               injector_options={"misplacement": {"magnitude": (0.0, 0.12)}})  # fmt: skip
    per = s["resampling"]["misplacement"]
    assert per["resampled"] >= 1 and per["extra_attempts"] >= per["resampled"]
    assert any("misplacement" in r for r in per["reasons"])
    assert s["resampled"] == per["resampled"] and s["resample_rate"] > 0
    man = json.loads((tmp_path / "r" / "manifest.json").read_text())
    assert man["resampling"]["per_mode"]["misplacement"]["resampled"] == per["resampled"]
    kept = [e for e in load_split(tmp_path / "r" / "test.h5") if e.failure == "misplacement"]
    assert len(kept) == 3  # every requested failure episode was kept ...
    assert not any(e.meta["outcome"]["task_success"] for e in kept)  # ... and really fails


# ------------------------------------------------------------------ errors
@pytest.mark.parametrize(
    ("kw", "exc", "needle"),
    [
        ({"task": "kitchen"}, UnknownNameError, "known tasks: table_setting"),
        ({"failures": ["teleport"]}, UnknownNameError, "valid: misplacement"),
        ({"failures": ["order_violation"]}, UnknownNameError, "not applicable"),
        ({"benign": ["fog"]}, UnknownNameError, "valid: distractor"),
        ({"n_train": 0}, ConfigError, "n_train must be >= 1"),
        ({"n_calib": -1}, ConfigError, "n_calib must be >= 0"),
        ({"n_test_per_mode": -2}, ConfigError, "n_test_per_mode"),
        ({"workers": 0}, ConfigError, "workers"),
        ({"executor": "dask"}, ConfigError, "executor"),
        ({"perception": "lidar"}, ConfigError, "perception"),
        ({"seed": -1}, ConfigError, "seed"),
        ({"injector_options": {"drop": {"speed": 1}}}, ConfigError, "unknown option"),
    ],
)
def test_one_line_errors(tmp_path, kw, exc, needle) -> None:
    args = {"task": TASK, "out": tmp_path / "x", **SMALL, **kw}
    with pytest.raises(exc) as err:
        _quiet(**args)
    assert needle in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "x").exists()  # nothing written


def test_small_calib_only_warns(tmp_path) -> None:
    with pytest.warns(UserWarning, match="alpha=0.05"):
        s = gen.generate_dataset(TASK, tmp_path / "w", n_train=1, n_calib=3, n_test_per_mode=0)
    assert s["splits"] == {"train": 1, "calib": 3, "test": 0} and s["warnings"]


def test_existing_directory_needs_resume_or_overwrite(small) -> None:
    out, _ = small
    with pytest.raises(ConfigError, match="--resume or --overwrite"):
        _quiet(task=TASK, out=out, seed=3, **SMALL)
    with pytest.raises(ConfigError, match="other settings"):
        _quiet(task=TASK, out=out, seed=4, resume=True, **SMALL)
    with pytest.raises(ConfigError, match="not both"):
        _quiet(task=TASK, out=out, seed=3, resume=True, overwrite=True, **SMALL)
    again = _quiet(task=TASK, out=out, seed=3, resume=True, **SMALL)  # complete: nothing to do
    assert again["generated"] == 0 and again["reused"] == again["episodes"]


# ------------------------------------------------------------------ interruption
class Interrupt:
    """Wrap ``run_job`` to raise KeyboardInterrupt once ``n`` jobs have run."""

    def __init__(self, n: int) -> None:
        self.n, self.calls = n, 0
        self.real = gen.run_job

    def __call__(self, job, cfg):
        if self.calls >= self.n:
            raise KeyboardInterrupt
        self.calls += 1
        return self.real(job, cfg)


def test_resume_after_interruption(small, tmp_path, monkeypatch) -> None:
    ref, _ = small
    out = tmp_path / "ds"
    monkeypatch.setattr(gen, "run_job", Interrupt(5))
    with pytest.raises(KeyboardInterrupt):
        _quiet(task=TASK, out=out, seed=3, **SMALL)
    assert len(list((out / ".work").rglob("*.h5"))) == 5 and not (out / "train.h5").exists()
    monkeypatch.undo()
    s = _quiet(task=TASK, out=out, seed=3, resume=True, **SMALL)
    assert s["reused"] == 5 and s["generated"] == s["episodes"] - 5
    assert _digests(out) == _digests(ref)
    # more episodes later: the complete dataset's episodes are kept
    more = _quiet(task=TASK, out=out, seed=3, resume=True, n_train=3, n_calib=1, n_test_per_mode=1)
    assert more["generated"] == 1 and more["reused"] == s["episodes"]
    assert _digests(out)["train"][:2] == _digests(ref)["train"]


def test_overwrite_keeps_the_old_dataset_until_the_new_one_is_complete(
    small, tmp_path, monkeypatch
) -> None:
    out = tmp_path / "ds"
    _quiet(task=TASK, out=out, seed=3, n_train=1, n_calib=1, n_test_per_mode=0)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    monkeypatch.setattr(gen, "run_job", Interrupt(2))
    with pytest.raises(KeyboardInterrupt):
        _quiet(task=TASK, out=out, seed=9, overwrite=True, **SMALL)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    monkeypatch.undo()
    s = _quiet(task=TASK, out=out, seed=9, overwrite=True, n_train=1, n_calib=1, n_test_per_mode=0)
    assert s["generated"] == 2 and json.loads((out / "manifest.json").read_text())["seed"] == 9


# ------------------------------------------------------------------ executors
def test_process_pool_and_ray_give_the_same_digests(tmp_path) -> None:
    pytest.importorskip("ray")
    kw = {"task": TASK, "seed": 11, "n_train": 2, "n_calib": 1, "n_test_per_mode": 1,
          "failures": ["drop"], "benign": ["lighting"]}  # fmt: skip
    serial = _quiet(out=tmp_path / "serial", workers=1, **kw)
    pool = _quiet(out=tmp_path / "pool", workers=2, **kw)
    pool3 = _quiet(out=tmp_path / "pool3", workers=3, **kw)  # this process and two others
    ray_ = _quiet(out=tmp_path / "ray", workers=2, executor="ray", **kw)
    assert serial["episodes"] == pool["episodes"] == pool3["episodes"] == ray_["episodes"] == 6
    ref = _digests(tmp_path / "serial")
    assert _digests(tmp_path / "pool") == ref
    assert _digests(tmp_path / "pool3") == ref
    assert _digests(tmp_path / "ray") == ref
    assert FEEDER not in {t.name for t in threading.enumerate()}
    rows = lambda d: json.loads((tmp_path / d / "manifest.json").read_text())["episodes"]  # noqa: E731
    assert [r["sha256"] for r in rows("ray")] == [r["sha256"] for r in rows("serial")]


def test_longest_jobs_are_handed_out_first() -> None:
    jobs = gen.plan_jobs(3, 2, 2, ["drop", "swap"], ["lighting"])
    order = gen._longest_first(jobs)
    assert sorted(order, key=jobs.index) == jobs  # a permutation
    kinds = ["failure" if j.failure else "benign" if j.benign else "nominal" for j in order]
    assert kinds == ["failure"] * 4 + ["benign"] * 2 + ["nominal"] * 7
    assert [j for j in order if j.failure is None and not j.benign] == [
        j for j in jobs if j.mode == "nominal"
    ]  # equals keep the plan's order


def _pool_cfg(**kw):
    return gen.GenConfig(TASK, 0, "projection", False, **kw)


def test_a_failure_in_a_pool_process_stops_the_run(monkeypatch) -> None:
    """This process's jobs succeed (run_job patched here only); the pool's fail (a bad image
    size, checked inside the rollout): the pool's error is raised here, the feeder ends."""
    real, good, here = gen.run_job, _pool_cfg(), []

    def ok_here(job, cfg):
        here.append(job)
        return real(job, good)

    monkeypatch.setattr(gen, "run_job", ok_here)
    got: list = []
    with pytest.raises(ConfigError, match=r"image_size \(0, 0\) must be within"):
        gen._run_pool(gen.plan_jobs(8, 0, 0, [], []), _pool_cfg(image_size=(0, 0)), 2,
                      lambda job, res: got.append(job))  # fmt: skip
    assert here and got and all(j in here for j in got)  # only this process's came back
    assert FEEDER not in {t.name for t in threading.enumerate()}


def test_a_failure_in_this_process_stops_the_pool(monkeypatch) -> None:
    def fail(job, cfg):
        raise gen.GenerationError(f"{job.episode_id}: no episode")

    monkeypatch.setattr(gen, "run_job", fail)
    with pytest.raises(gen.GenerationError, match="no episode"):
        gen._run_pool(gen.plan_jobs(4, 0, 0, [], []), _pool_cfg(), 2, lambda job, res: None)
    assert FEEDER not in {t.name for t in threading.enumerate()}


@pytest.mark.slow
def test_a_local_ray_cluster_through_ray_address_gives_the_local_digests(tmp_path) -> None:
    """scripts/ray_cluster_check.sh: a Ray head (and worker) started on loopback, ``watchdog
    generate --executor ray`` sent to it through RAY_ADDRESS, against a local pool run."""
    pytest.importorskip("ray")
    if not (Path(sys.executable).parent / "ray").is_file():
        pytest.skip("no ray command next to this interpreter")
    script = Path(__file__).resolve().parents[1] / "scripts" / "ray_cluster_check.sh"
    env = dict(os.environ, PYTHON=sys.executable)
    env.pop("RAY_ADDRESS", None)
    proc = subprocess.run(["bash", str(script), str(tmp_path), "--video"], env=env,
                          capture_output=True, text=True, timeout=900, check=False)  # fmt: skip
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    assert proc.stdout.strip().splitlines()[-1].startswith("identical: 7 episodes, 7 videos")
    summary = json.loads((tmp_path / "ray.json").read_text())
    assert summary["executor"] == "ray" and summary["generated"] == 7
    # checked here too, independently of the script: episodes, manifests and mp4 bytes
    assert _digests(tmp_path / "ray") == _digests(tmp_path / "local")
    rows = {d: json.loads((tmp_path / d / "manifest.json").read_text())["episodes"]
            for d in ("ray", "local")}  # fmt: skip
    assert [r["video_sha256"] for r in rows["ray"]] == [r["video_sha256"] for r in rows["local"]]
    for r in rows["ray"]:
        assert (
            hashlib.sha256((tmp_path / "ray" / r["video"]).read_bytes()).hexdigest()
            == (r["video_sha256"])
        )


# ------------------------------------------------------------------ CLI
def test_cli_generate(tmp_path, capsys) -> None:
    argv = ["generate", "--task", TASK, "--out", str(tmp_path / "c"), "--seed", "1", "--train", "1",
            "--calib", "0", "--test-per-mode", "1", "--failures", "swap", "--benign", ""]  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["modes"] == {"nominal": 1, "swap": 1}
    assert main([*argv[:-4], "--failures", "wrong_bin,teleport"]) == 1
    err = capsys.readouterr().err.strip()
    assert "teleport" in err and len(err.splitlines()) == 1
    ep = load_split(tmp_path / "c" / "test.h5")[1]
    assert ep.failure == "swap" and np.array_equal(
        ep.labels[ep.onset_step :], np.ones(ep.T - ep.onset_step)
    )
