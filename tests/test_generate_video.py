"""The one rendered case: a tiny --video dataset (mask perception, 64x64) and the mask onset.

Checks the mp4 layout (``videos/<split>/<id>.mp4``, ``meta["video"]`` relative to the dataset
dir), and that the onset computed from the physics-only twin is exact for mask positions too:
the *rendered* nominal twin has the same mask centroids and validity up to the onset.
"""

from __future__ import annotations

import hashlib
import json
import warnings

import numpy as np
import pytest

import failure_injectors as fi
from watchdog.dataset import load_split
from watchdog.generate import generate_dataset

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
