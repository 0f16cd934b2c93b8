"""``watchdog track``: a video to an Episode-compatible track file, and --compare on a dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from watchdog.cli import main
from watchdog.dataset import load_split, write_split
from watchdog.episode import Episode
from watchdog.perception import OracleInitialiser, OracleTracker
from watchdog.perception.frames import read_frames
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
    frames, fps = read_frames(mp4)
    assert frames.shape == (*ent.shape, 3) and frames.dtype == np.uint8 and fps == pytest.approx(15)
    assert read_frames(mp4, max_frames=5)[0].shape[0] == 5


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


def _dataset(root: Path) -> None:
    """train/calib/test of synthetic videos; test episodes get a fake failure half-way."""
    names = ("obj0", "obj1", "gripper")
    for split, seeds in (("train", range(4)), ("calib", range(10, 13)), ("test", range(20, 24))):
        eps = []
        for k, s in enumerate(seeds):
            frames, ent, _ = moving_shapes(T=24, size=(64, 64), n_objects=2, seed=s)
            rel = f"videos/{split}_{s}.mp4"
            (root / "videos").mkdir(parents=True, exist_ok=True)
            _write_mp4(root / rel, frames)
            init = OracleInitialiser(ent[0], names).initialise(frames[0], "synthetic")
            gt = OracleTracker(ent, interpolate=False).track(frames, init.boxes, init.found)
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
                    meta={"video": rel, "init_boxes": [b.tolist() for b in init.boxes]},
                )
            )
        write_split(root / f"{split}.h5", eps)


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
