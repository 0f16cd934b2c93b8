"""The rendered cases: tiny --video datasets (mask perception, 64x64), the mask onset, and the
stored perception ground truth.

Checks the mp4 layout (``videos/<split>/<id>.mp4``, ``meta["video"]`` relative to the dataset
dir), and that the onset computed from the physics-only twin is exact for mask positions too:
the *rendered* nominal twin has the same mask centroids and validity up to the onset. Then the
``ground_truth`` groups: they agree with the mask positions and with an independent replay of
the segmentation, and ``watchdog track --compare`` runs on them (a distractor episode included)
in an interpreter that cannot import the simulator.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import warnings

import numpy as np
import pytest

import failure_injectors as fi
from failure_injectors.generate import generate_dataset
from watchdog.io.dataset import load_split
from watchdog.perception.groundtruth import read_ground_truth

TASK = "conveyor_sorting"
SIZE = (64, 64)


@pytest.fixture(scope="module")
def video_ds(tmp_path_factory):
    out = tmp_path_factory.mktemp("vid") / "ds"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        summary = generate_dataset(
            TASK, out, seed=2, n_train=1, n_calib=0, n_test_per_mode=1, failures=["drop"],
            benign=[], video=True, image_size=SIZE,
        )  # fmt: skip
    return out, summary


def test_videos_and_mask_positions(video_ds) -> None:
    out, summary = video_ds
    assert summary["perception"] == "mask" and summary["video"]
    man = json.loads((out / "manifest.json").read_text())
    for split in ("train", "test"):
        for ep in load_split(out / f"{split}.h5"):
            rel = f"videos/{split}/{ep.episode_id}.mp4"
            assert ep.meta["video"] == rel and ep.video_path() == (out / rel).resolve()
            assert ep.meta["positions_source"] == "mask" and ep.image_size == SIZE
            row = next(r for r in man["episodes"] if r["episode_id"] == ep.episode_id)
            assert row["video"] == rel
            assert row["video_sha256"] == hashlib.sha256((out / rel).read_bytes()).hexdigest()
    assert not list(out.rglob("*.tmp*")) and not (out / ".work").exists()
    cv2 = pytest.importorskip("cv2")
    ep = load_split(out / "test.h5")[1]
    cap = cv2.VideoCapture(str(ep.video_path()))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert n == ep.T


def test_mask_onset_is_exact_against_the_rendered_twin(video_ds) -> None:
    out, _ = video_ds
    ep = next(e for e in load_split(out / "test.h5") if e.failure == "drop")
    k = ep.onset_step
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    twin = fi.make_episode(
        TASK, ep.seed, render=True, perception="mask", image_size=SIZE,
        on_record=lambda i, p, v: seen.append((p, v)),
    )  # fmt: skip
    assert twin.meta["positions_source"] == "mask" and twin.failure == "nominal"
    np.testing.assert_array_equal(ep.positions[:k], twin.positions[:k])
    np.testing.assert_array_equal(ep.valid[:k], twin.valid[:k])
    assert (
        not np.array_equal(ep.world_positions[k], twin.world_positions[k])
        or not np.array_equal(ep.proprio[k], twin.proprio[k])
        or not np.array_equal(ep.actions[k], twin.actions[k])
    )
    # on_record with mask perception: the live values are the episode's wherever observed
    pos = np.stack([p for p, _ in seen])
    valid = np.stack([v for _, v in seen])
    np.testing.assert_array_equal(valid, twin.valid)
    np.testing.assert_array_equal(pos[twin.valid], twin.positions[twin.valid])


# ----------------------------------------------------------------------------- stored ground truth
@pytest.fixture(scope="module")
def distractor_ds(tmp_path_factory):
    """table_setting with a distractor (a MocapBody model edit) and a drop, 64x64, seed 31."""
    out = tmp_path_factory.mktemp("gt") / "ds"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        generate_dataset(
            "table_setting", out, seed=31, n_train=2, n_calib=1, n_test_per_mode=1,
            failures=["drop"], benign=["distractor"], video=True, image_size=SIZE,
        )  # fmt: skip
    return out


def test_ground_truth_is_stored_per_episode(video_ds) -> None:
    out, _ = video_ds
    for split in ("train", "test"):
        eps, truths = load_split(out / f"{split}.h5"), read_ground_truth(out / f"{split}.h5")
        assert len(truths) == len(eps)
        for ep, gt in zip(eps, truths, strict=True):
            assert gt is not None and (gt.T, gt.C, gt.image_size) == (ep.T, ep.C, ep.image_size)
            # the renderer's mask reduction (the positions) and the recorder's agree
            np.testing.assert_array_equal(gt.valid, ep.valid)
            np.testing.assert_allclose(gt.centroids[gt.valid], ep.positions[ep.valid], atol=1e-9)
            assert np.isnan(gt.centroids[gt.pixels == 0]).all()
            assert gt.present0.all() and (gt.boxes0[:, 2:] > gt.boxes0[:, :2]).all()
    man = json.loads((out / "manifest.json").read_text())
    assert "ground_truth" in man["ground_truth"]


def test_resume_regenerates_an_episode_without_ground_truth(video_ds, tmp_path) -> None:
    import h5py

    out, _ = video_ds
    old = tmp_path / "old"
    shutil.copytree(out, old)
    with h5py.File(old / "test.h5", "r+") as f:
        del f["episodes"]["000001"]["ground_truth"]  # as written before the group existed
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        summary = generate_dataset(
            TASK, old, seed=2, n_train=1, n_calib=0, n_test_per_mode=1, failures=["drop"],
            benign=[], video=True, image_size=SIZE, resume=True,
        )  # fmt: skip
    assert summary["generated"] == 1 and summary["reused"] == 2
    want, got = read_ground_truth(out / "test.h5")[1], read_ground_truth(old / "test.h5")[1]
    assert want is not None and got is not None
    np.testing.assert_array_equal(got.centroids, want.centroids)
    np.testing.assert_array_equal(got.boxes0, want.boxes0)


def test_stored_truth_matches_an_independent_replay(distractor_ds) -> None:
    """OracleTracker / OracleInitialiser on the replayed segmentation reproduce the stored truth."""
    from watchdog.evaluation.tracking import compare_episode
    from watchdog.perception import OracleInitialiser, OracleTracker

    eps, truths = (
        load_split(distractor_ds / "test.h5"),
        read_ground_truth(distractor_ds / "test.h5"),
    )
    ((ep, gt),) = [(e, g) for e, g in zip(eps, truths, strict=True) if e.benign == ("distractor",)]
    assert gt is not None
    assert ep.meta["variation"]["edit"]  # a model edit: the old compare could not replay it
    seg: list[np.ndarray] = []
    rgb0: list[np.ndarray] = []

    def on_frame(i: int, rgb: np.ndarray, ent: np.ndarray) -> None:
        seg.append(ent.copy())
        if i == 0:
            rgb0.append(rgb.copy())

    fi.make_episode(
        "table_setting", ep.seed, benign=["distractor"], render=True, image_size=SIZE,
        attempt=ep.meta["generation"]["attempt"], on_frame=on_frame, check=False,
    )  # fmt: skip
    ent = np.stack(seg)
    init = OracleInitialiser(ent[0], ep.entity_names).initialise(rgb0[0], ep.task)
    np.testing.assert_array_equal(init.boxes, gt.boxes0)
    frames = np.zeros((*ent.shape, 3), np.uint8)
    tracks = OracleTracker(ent, interpolate=False).track(frames, gt.boxes0, gt.present0)
    c = compare_episode(tracks, gt, episode_id=ep.episode_id)
    assert np.nanmax(c.errors) < 1e-9 and c.valid_agree.all() and c.switches.sum() == 0


def test_first_frames_are_rendered(distractor_ds) -> None:
    """Frame 0 of every mp4 is a real image, also right after a distractor episode switched
    the renderer to another model (it came out black before: another model's buffer)."""
    from watchdog.io.video import read_frames

    for ep in load_split(distractor_ds / "test.h5"):
        frames = read_frames(ep.video_path(), stop=2)
        assert abs(float(frames[0].mean()) - float(frames[1].mean())) < 5.0, ep.episode_id


_NO_SIM = """
import runpy, sys
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("sim_tasks", "failure_injectors", "mujoco"):
            raise ImportError(f"blocked: {name}")
sys.meta_path.insert(0, _Block())
sys.argv = ["watchdog", *sys.argv[1:]]
from watchdog.cli import main
rc = main(sys.argv[1:])
assert not any(m.split(".")[0] in ("sim_tasks", "failure_injectors", "mujoco") for m in sys.modules)
sys.exit(rc)
"""


def _cli_without_sim(*args: str) -> subprocess.CompletedProcess[str]:
    """``watchdog ARGS`` in a fresh interpreter where the simulator cannot be imported."""
    return subprocess.run(
        [sys.executable, "-c", _NO_SIM, *args], capture_output=True, text=True, timeout=600
    )


def test_compare_reads_only_the_dataset(distractor_ds, tmp_path) -> None:
    js = tmp_path / "cmp.json"
    res = _cli_without_sim(
        "track", "--data", str(distractor_ds), "--tracker", "opencv", "--compare",
        "--json", str(js), "--alpha", "0.5",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    r = json.loads(js.read_text())
    assert r["n_episodes"] == {"train": 2, "calib": 1, "test": 3}
    assert set(r["per_mode"]) == {"nominal", "distractor", "drop"}
    for k in ("median_px", "p90_px", "validity_agreement", "identity_switches"):
        assert k in r and k in r["per_mode"]["distractor"] and k in r["per_entity"]["knife"]
    assert r["ground_truth"].startswith("stored")
    # a colour tracker at 64x64 stays within a couple of pixels of the mask centroids
    assert r["median_px"] < 2.0 and r["validity_agreement"] > 0.9
    assert 0 <= r["aupr_oracle"]["tpc"] <= 1 and 0 <= r["aupr_tracked"]["tpc"] <= 1
    assert "AUPR oracle" in res.stdout


def test_oracle_compare_has_zero_error(distractor_ds, tmp_path) -> None:
    js = tmp_path / "oracle.json"
    res = _cli_without_sim(
        "track", "--data", str(distractor_ds), "--tracker", "oracle", "--compare",
        "--json", str(js), "--detectors", "",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    r = json.loads(js.read_text())
    assert r["median_px"] == 0.0 and r["max_px"] == 0.0
    assert r["validity_agreement"] == 1.0 and r["identity_switches"] == 0


def test_compare_without_stored_truth_says_regenerate(distractor_ds, tmp_path) -> None:
    import h5py

    old = tmp_path / "old"
    shutil.copytree(distractor_ds, old)
    with h5py.File(old / "test.h5", "r+") as f:
        del f["episodes"]["000001"]["ground_truth"]
    res = _cli_without_sim(
        "track", "--data", str(old), "--tracker", "opencv", "--compare", "--detectors", ""
    )
    errors = [ln for ln in res.stderr.splitlines() if "error:" in ln]
    assert res.returncode == 1 and "Traceback" not in res.stderr, res.stderr
    assert len(errors) == 1 and "no stored perception ground truth" in errors[0]
    assert "watchdog generate --video" in errors[0]
