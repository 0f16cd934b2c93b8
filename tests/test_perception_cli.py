"""``watchdog track``: a video to an Episode-compatible track file, and --compare on a dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from watchdog.cli import main
from watchdog.core.episode import Episode
from watchdog.core.errors import DatasetError
from watchdog.evaluation.tracking import compare_episode
from watchdog.io.dataset import load_split, write_split
from watchdog.io.video import probe, read_frames
from watchdog.perception import OracleInitialiser, OracleTracker
from watchdog.perception.groundtruth import (
    GroundTruth,
    MaskRecorder,
    read_ground_truth,
    write_ground_truth,
)
from watchdog.perception.synthetic import moving_shapes

pytest.importorskip("cv2")
imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")


def _write_mp4(path: Path, frames: np.ndarray, fps: float = 15.0) -> None:
    _, H, W, _ = frames.shape
    w = imageio_ffmpeg.write_frames(
        str(path), (W, H), fps=fps, codec="libx264", quality=9, macro_block_size=1
    )
    w.send(None)
    for f in frames:
        w.send(np.ascontiguousarray(f))
    w.close()


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, np.ndarray]:
    d = tmp_path_factory.mktemp("trackcli")
    frames, ent, _ = moving_shapes(T=20, size=(96, 96), n_objects=4, seed=4)
    mp4, seg = d / "clip.mp4", d / "clip_seg.npz"
    _write_mp4(mp4, frames)
    np.savez_compressed(seg, entity_image=ent)
    return mp4, seg, ent


def test_read_frames(video) -> None:
    mp4, _, ent = video
    frames, fps = read_frames(mp4), probe(mp4).fps
    assert frames.shape == (*ent.shape, 3) and frames.dtype == np.uint8 and fps == pytest.approx(15)
    assert read_frames(mp4, stop=5).shape[0] == 5


def test_track_video_writes_episode_file(video, tmp_path, capsys) -> None:
    mp4, seg, _ = video
    out, js = tmp_path / "track.h5", tmp_path / "track.json"
    # 4 synthetic objects + gripper stand in for the 5 table_setting entities
    rc = main(
        [
            "track",
            "--video",
            str(mp4),
            "--task",
            "table_setting",
            "--initialiser",
            "oracle",
            "--tracker",
            "opencv",
            "--segmentation",
            str(seg),
            "--out",
            str(out),
            "--json",
            str(js),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    (ep,) = load_split(out)
    assert ep.task == "table_setting" and ep.T == 20 and ep.C == 5 and not ep.is_failure
    assert ep.labels.sum() == 0 and ep.meta["perception"]["tracker"] == "opencv"
    summary = json.loads(js.read_text())
    assert summary["initialisation"]["missing"] == []
    assert main(["info", str(out)]) == 0
    # the oracle tracker reproduces the segmentation's centroids
    rc = main(
        [
            "track",
            "--video",
            str(mp4),
            "--task",
            "table_setting",
            "--tracker",
            "oracle",
            "--segmentation",
            str(seg),
            "--out",
            str(tmp_path / "o.h5"),
        ]
    )
    assert rc == 0
    (o,) = load_split(tmp_path / "o.h5")
    err = np.linalg.norm(o.positions - ep.positions, axis=-1)[o.valid & ep.valid]
    assert np.median(err) < 1.0


def test_track_video_with_given_boxes(video, tmp_path) -> None:
    mp4, _, ent = video
    init = OracleInitialiser(ent[0], [f"e{i}" for i in range(5)]).initialise(
        np.zeros((96, 96, 3), np.uint8), "x"
    )
    rows = [None if not f else b.tolist() for b, f in zip(init.boxes, init.found, strict=True)]
    rows[2] = None
    rc = main(
        [
            "track",
            "--video",
            str(mp4),
            "--task",
            "table_setting",
            "--initialiser",
            "boxes",
            "--boxes",
            json.dumps(rows),
            "--out",
            str(tmp_path / "b.h5"),
        ]
    )
    assert rc == 0
    (ep,) = load_split(tmp_path / "b.h5")
    assert not ep.valid[:, 2].any() and ep.valid[:, 1].all()


@pytest.mark.parametrize(
    ("extra", "msg"),
    [
        (
            ["--video", "/nonexistent.mp4", "--task", "table_setting", "--out", "x.h5"],
            "does not exist",
        ),
        (["--video", "{mp4}", "--task", "nope", "--out", "x.h5"], "no VLM prompt"),
        (["--video", "{mp4}", "--task", "table_setting", "--out", "x.h5"], "needs --segmentation"),
        (
            [
                "--video",
                "{mp4}",
                "--task",
                "table_setting",
                "--initialiser",
                "qwen3vl",
                "--tracker",
                "opencv",
                "--out",
                "x.h5",
            ],
            "--qwen-model",
        ),
        (
            [
                "--video",
                "{mp4}",
                "--task",
                "table_setting",
                "--initialiser",
                "boxes",
                "--boxes",
                "[[0,0,1]]",
                "--out",
                "x.h5",
            ],
            "--boxes",
        ),
        (
            [
                "--video",
                "{mp4}",
                "--task",
                "table_setting",
                "--initialiser",
                "boxes",
                "--boxes",
                "[[0,0,5,5],null,null,null,[1,1,1,9]]",
                "--out",
                "x.h5",
            ],
            "box of 'gripper' is degenerate",
        ),
        (
            [
                "--video",
                "{mp4}",
                "--task",
                "table_setting",
                "--initialiser",
                "boxes",
                "--boxes",
                "[[0,0,5,5],null,null,null,null]",
                "--tracker",
                "sam2",
                "--out",
                "x.h5",
            ],
            "--sam2-checkpoint",
        ),
        (
            [
                "--video",
                "{mp4}",
                "--task",
                "table_setting",
                "--initialiser",
                "boxes",
                "--boxes",
                "[[0,0,5,5],null,null,null,null]",
                "--tracker",
                "sam2",
                "--sam2-checkpoint",
                "/no/ckpt.pt",
                "--out",
                "x.h5",
            ],
            "does not exist",
        ),
        (["--video", "{mp4}", "--task", "table_setting", "--out", "x.txt"], ".h5"),
        (["--data", "/nonexistent", "--compare"], "not a dataset directory"),
        (["--data", "{dir}", "--tracker", "opencv"], "--compare"),
    ],
)
def test_errors_are_one_line(video, tmp_path, capsys, extra: list[str], msg: str) -> None:
    mp4, _, _ = video
    argv = [a.replace("{mp4}", str(mp4)).replace("{dir}", str(tmp_path)) for a in extra]
    argv = [str(tmp_path / a) if a in ("x.h5", "x.txt") else a for a in argv]
    rc = main(["track", *argv])
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if "error:" in ln]
    assert rc == 1 and len(errors) == 1 and msg in errors[0] and "Traceback" not in err


def test_unreadable_video(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 100)
    assert (
        main(
            [
                "track",
                "--video",
                str(bad),
                "--task",
                "table_setting",
                "--out",
                str(tmp_path / "x.h5"),
            ]
        )
        == 1
    )
    assert "cannot read video" in capsys.readouterr().err


def _record(frames: np.ndarray, ent: np.ndarray, C: int) -> GroundTruth:
    rec = MaskRecorder(C)
    for i, (f, e) in enumerate(zip(frames, ent, strict=True)):
        rec(i, f, e)
    return rec.result()


def _dataset(root: Path, *, truth: bool = True) -> None:
    """train/calib/test of synthetic videos with stored ground truth; test episodes get a fake
    failure half-way."""
    names = ("obj0", "obj1", "gripper")
    for split, seeds in (("train", range(4)), ("calib", range(10, 13)), ("test", range(20, 24))):
        eps, truths = [], []
        for k, s in enumerate(seeds):
            frames, ent, _ = moving_shapes(T=24, size=(64, 64), n_objects=2, seed=s)
            rel = f"videos/{split}_{s}.mp4"
            (root / "videos").mkdir(parents=True, exist_ok=True)
            _write_mp4(root / rel, frames)
            init = OracleInitialiser(ent[0], names).initialise(frames[0], "synthetic")
            gt = OracleTracker(ent, interpolate=False).track(frames, init.boxes, init.found)
            truths.append(_record(frames, ent, len(names)))
            fail = split == "test" and k % 2 == 1
            onset = 12 if fail else None
            labels = np.zeros(24, np.int8)
            if fail:
                labels[12:] = 1
            eps.append(
                Episode(
                    task="synthetic",
                    entity_names=names,
                    entity_classes=np.arange(3),
                    positions=gt.positions,
                    valid=gt.valid,
                    labels=labels,
                    image_size=(64, 64),
                    fps=15,
                    failure="drop" if fail else "nominal",
                    onset_step=onset,
                    seed=s,
                    episode_id=f"{split}-{s}",
                    meta={"video": rel},
                )
            )
        write_split(root / f"{split}.h5", eps)
        if truth:
            write_ground_truth(root / f"{split}.h5", truths)


def test_compare_on_dataset(tmp_path, capsys) -> None:
    _dataset(tmp_path / "ds")
    js = tmp_path / "cmp.json"
    rc = main(
        [
            "track",
            "--data",
            str(tmp_path / "ds"),
            "--tracker",
            "opencv",
            "--compare",
            "--json",
            str(js),
            "--detectors",
            "tpc",
            "--max-episodes",
            "4",
            "--alpha",
            "0.4",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    r = json.loads(js.read_text())
    for k in (
        "tracker",
        "median_px",
        "p90_px",
        "identity_switches",
        "aupr_oracle",
        "aupr_tracked",
        "validity_agreement",
        "per_entity",
    ):
        assert k in r
    assert r["tracker"] == "opencv" and r["n_episodes"] == {"train": 4, "calib": 3, "test": 4}
    assert r["median_px"] < 1.5 and r["identity_switches"] == 0
    assert 0 <= r["aupr_oracle"]["tpc"] <= 1 and 0 <= r["aupr_tracked"]["tpc"] <= 1
    assert "AUPR oracle" in capsys.readouterr().out


def test_mask_recorder_matches_the_oracle_backends() -> None:
    """The recorder's bincount reduction equals OracleTracker / OracleInitialiser on the masks."""
    frames, ent, names = moving_shapes(T=30, size=(96, 80), n_objects=3, seed=7)
    gt = _record(frames, ent, len(names))
    init = OracleInitialiser(ent[0], names).initialise(frames[0], "synthetic")
    np.testing.assert_array_equal(gt.boxes0, init.boxes)
    tr = OracleTracker(ent, interpolate=False).track(frames, init.boxes, init.found)
    np.testing.assert_array_equal(gt.valid, tr.valid)
    np.testing.assert_allclose(gt.centroids[gt.valid], tr.raw[tr.valid], atol=1e-9)
    assert (~gt.valid).any(), "the synthetic video hides an object for a few frames"
    c = compare_episode(tr, gt)
    assert np.nanmax(c.errors) < 1e-9 and c.valid_agree.all() and c.switches.sum() == 0
    # the comparison is not blind: ground truth moved by (3, 4) px reads as a 5 px error
    moved = GroundTruth(gt.boxes0, gt.centroids + np.array([3.0, 4.0]), gt.valid, gt.image_size)
    np.testing.assert_allclose(compare_episode(tr, moved).errors[gt.valid], 5.0, atol=1e-9)


def test_ground_truth_round_trip_and_errors(tmp_path) -> None:
    _dataset(tmp_path / "ds")
    f = tmp_path / "ds" / "test.h5"
    truths = read_ground_truth(f)
    eps = load_split(f)  # the episode readers ignore the extra group
    assert len(truths) == len(eps) == 4
    frames, ent, _ = moving_shapes(T=24, size=(64, 64), n_objects=2, seed=20)
    again = _record(frames, ent, 3)
    got = truths[0]
    assert got is not None and got.min_pixels == 4 and got.pixels is not None
    np.testing.assert_array_equal(got.centroids, again.centroids)
    np.testing.assert_array_equal(got.pixels, again.pixels)
    with pytest.raises(DatasetError, match="3 ground truths for 4 episodes"):
        write_ground_truth(f, truths[:3])
    short = _record(frames[:10], ent[:10], 3)
    with pytest.raises(DatasetError, match="T=10"):
        write_ground_truth(f, [short, None, None, None])
    with pytest.raises(DatasetError, match="centroids must be"):
        GroundTruth(got.boxes0, got.centroids[:, :2], got.valid, got.image_size)


def test_oracle_compare_is_exact(tmp_path) -> None:
    _dataset(tmp_path / "ds")
    js = tmp_path / "o.json"
    argv = ["track", "--data", str(tmp_path / "ds"), "--tracker", "oracle", "--compare"]
    assert main([*argv, "--detectors", "", "--json", str(js)]) == 0
    r = json.loads(js.read_text())
    assert r["max_px"] == 0.0 and r["validity_agreement"] == 1.0 and r["identity_switches"] == 0
    assert r["per_mode"]["nominal"]["episodes"] == 2 and r["per_mode"]["drop"]["episodes"] == 2


def test_compare_without_ground_truth_is_one_line(tmp_path, capsys) -> None:
    _dataset(tmp_path / "ds", truth=False)
    rc = main(["track", "--data", str(tmp_path / "ds"), "--tracker", "opencv", "--compare"])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert rc == 1 and len(lines) == 1 and "Traceback" not in err
    assert "no stored perception ground truth" in lines[0] and "regenerate" in lines[0]
