"""Multi-view recording (issue 18 item 4): named views per scene, ``rollout(cameras=...,
track_camera=...)``, ``watchdog generate --cameras / --track-camera`` and the LeRobot export's
one ``observation.images.<view>`` video per view.

The default single view must stay bit for bit what it was: the extra ``front`` camera changes
neither the physics nor the ``main`` camera's pixels and masks, ``top`` is ``main`` under another
name (the same mp4 bytes), and ``--cameras main`` is the single-view layout.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import sim_tasks
from failure_injectors.generate import generate_dataset
from sim_tasks import PinholeCamera, rollout
from sim_tasks.errors import SimError
from sim_tasks.mjcf import SceneVariation
from sim_tasks.rollout import scene_rng
from watchdog.cli import main as cli_main
from watchdog.core.episode import forward_fill
from watchdog.io.dataset import load_split
from watchdog.perception.groundtruth import read_ground_truth

SIZE = (48, 64)


@pytest.fixture(scope="module")
def table() -> sim_tasks.Scene:
    return sim_tasks.make_scene("table_setting")


def _frames(path: Path) -> int:
    cv2 = pytest.importorskip("cv2")
    cap = cv2.VideoCapture(str(path))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    return n


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ----------------------------------------------------------------------------- scene views
def test_views_per_scene_and_unknown_camera_is_one_line(table) -> None:
    assert table.views() == ("main", "front", "wrist", "top")
    assert table.view_camera("top") == "main" and not table.view_is_moving("front")
    assert table.view_is_moving("wrist")  # the mocap gripper's own camera
    assert sim_tasks.make_scene("conveyor_sorting").views() == ("main", "wrist", "top")
    with pytest.raises(SimError) as err:
        rollout(table, 0, render=True, cameras=["top", "side"], max_frames=2)
    msg = str(err.value)
    assert "'side'" in msg and "available: main, front, wrist, top" in msg and "\n" not in msg
    with pytest.raises(SimError, match="available: main, front, wrist, top"):
        rollout(table, 0, track_camera="left_wrist", max_frames=2)  # no arm, no wrist camera


def _without_views(spec: Any) -> None:
    spec.delete(spec.camera("front"))
    spec.delete(spec.camera("wrist"))


def test_extra_cameras_change_neither_physics_nor_main_pixels(table) -> None:
    """The scene as it was before the views (no ``front``, no ``wrist`` camera) renders the
    same episode."""
    old = table.with_variation(SceneVariation(edit=_without_views))
    assert old.views() == ("main", "top")
    digests = []
    for scene in (table, old):
        h = hashlib.sha256()

        def on_frame(i: int, rgb: np.ndarray, ent: np.ndarray, h: Any = h) -> None:
            h.update(rgb.tobytes())
            h.update(ent.tobytes())

        ep = rollout(scene, 3, render=True, on_frame=on_frame, max_frames=8, image_size=SIZE)
        digests.append((ep.digest(), h.hexdigest()))
        assert "cameras" not in ep.meta and ep.meta["camera"]["name"] == "main"
    assert digests[0] == digests[1]


# ----------------------------------------------------------------------------- rollout
def test_rollout_writes_one_video_per_view(table, tmp_path) -> None:
    paths = {v: tmp_path / f"{v}.mp4" for v in ("top", "front")}
    ep = rollout(table, 2, render=True, video_path=paths, max_frames=6, image_size=SIZE)
    single = rollout(
        table, 2, render=True, video_path=tmp_path / "main.mp4", max_frames=6, image_size=SIZE
    )
    assert ep.digest() == single.digest()  # more views: the same positions (track: main)
    assert ep.meta["cameras"] == ["top", "front"] and ep.meta["track_camera"] == "main"
    assert ep.meta["videos"] == {v: str(p) for v, p in paths.items()}
    assert ep.meta["video_path"] is None and single.meta["video_path"] == str(tmp_path / "main.mp4")
    # ``top`` is the main camera: the very bytes of the single-view video; ``front`` is not
    assert paths["top"].read_bytes() == (tmp_path / "main.mp4").read_bytes()
    assert paths["front"].read_bytes() != paths["top"].read_bytes()
    assert _frames(paths["front"]) == ep.T == _frames(paths["top"])
    with pytest.raises(Exception, match="need a video_path mapping"):
        rollout(table, 2, render=True, cameras=["top", "front"], video_path=tmp_path / "x.mp4")
    with pytest.raises(Exception, match="needs render=True"):
        rollout(table, 2, cameras=["front"])


def test_track_camera_gives_the_positions(table) -> None:
    main = rollout(table, 4, max_frames=10, image_size=SIZE)
    front = rollout(table, 4, max_frames=10, image_size=SIZE, track_camera="front")
    assert front.world_positions is not None
    np.testing.assert_array_equal(front.world_positions, main.world_positions)
    assert front.meta["camera"]["name"] == "front" and front.meta["track_camera"] == "front"
    table.reset(scene_rng(4))
    cam = PinholeCamera.from_mujoco(table.model, table.data, "front", *SIZE)
    raw, valid = cam.project(front.world_positions)
    np.testing.assert_array_equal(front.valid, valid)
    np.testing.assert_allclose(
        front.positions, forward_fill(np.where(valid[..., None], raw, np.nan), valid)
    )
    assert np.abs(front.positions - main.positions).max() > 5.0  # pixels: another viewpoint
    # rendered: the masks of the front camera, near its projection of the body origins
    masks = rollout(table, 4, render=True, max_frames=10, image_size=SIZE, track_camera="front")
    both = masks.valid & front.valid
    assert both[:, :4].all() and np.abs(masks.positions - front.positions)[both].max() < 6.0
    assert masks.meta["cameras"] == ["front"] and masks.meta["videos"] == {}


def test_wrist_track_camera_moves_with_the_gripper(table) -> None:
    """A wrist camera's projection is taken per frame: the gripper's own pixel stays put in its
    wrist view while it moves across the table, and the objects' pixels move."""
    ep = rollout(table, 1, fps=5, max_frames=15, image_size=SIZE, track_camera="wrist")
    assert ep.world_positions is not None
    g = list(ep.entity_names).index("gripper")
    assert np.linalg.norm(ep.world_positions[:, g] - ep.world_positions[0, g], axis=-1).max() > 0.05
    assert np.abs(ep.positions[:, g] - ep.positions[0, g]).max() < 1e-6
    # the camera's frame-0 pose would have kept the objects still: they are at rest early on
    assert np.abs(ep.positions[:, 0] - ep.positions[0, 0]).max() > 5.0


@pytest.mark.slow
def test_aloha_wrist_views(tmp_path) -> None:
    """ALOHA records its wrist cameras; a wrist track camera moves with its arm, so the
    projection of that arm's own end effector stays put in its image while the arm moves."""
    pytest.importorskip("gym_aloha")
    scene = sim_tasks.make_scene("table_setting", embodiment="aloha")
    assert scene.views()[-3:] == ("left_wrist", "right_wrist", "top")
    assert scene.view_is_moving("left_wrist") and not scene.view_is_moving("main")
    paths = {v: tmp_path / f"{v}.mp4" for v in ("top", "front", "left_wrist", "right_wrist")}
    ep = rollout(scene, 1, render=True, video_path=paths, max_frames=4, image_size=SIZE)
    assert all(_frames(p) == ep.T for p in paths.values())
    assert len({p.read_bytes() for p in paths.values()}) == 4
    wrist = rollout(scene, 1, fps=5, max_frames=12, image_size=SIZE, track_camera="right_wrist")
    g = list(wrist.entity_names).index("right_gripper")
    assert wrist.world_positions is not None
    moved = np.linalg.norm(wrist.world_positions[:, g] - wrist.world_positions[0, g], axis=-1)
    assert moved.max() > 0.02  # the right arm moves ...
    drift = np.abs(wrist.positions[:, g] - wrist.positions[0, g]).max()
    assert drift < 1e-6  # ... and its gripper's pixel in its own wrist view does not


# ----------------------------------------------------------------------------- generate
@pytest.fixture(scope="module")
def views_ds(tmp_path_factory):
    out = tmp_path_factory.mktemp("views") / "ds"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        summary = generate_dataset(
            "table_setting", out, seed=3, n_train=1, n_calib=0, n_test_per_mode=0,
            image_size=SIZE, fps=5, cameras=["top", "front"],
        )  # fmt: skip
    return out, summary


def test_generate_writes_one_mp4_per_view(views_ds) -> None:
    out, summary = views_ds
    assert summary["video"] and summary["perception"] == "mask"
    assert summary["cameras"] == ["top", "front"]
    man = json.loads((out / "manifest.json").read_text())
    assert man["config"]["cameras"] == ["top", "front"] and "track_camera" not in man["config"]
    (ep,) = load_split(out / "train.h5")
    rel = {v: f"videos/train/{ep.episode_id}.{v}.mp4" for v in ("top", "front")}
    assert ep.meta["videos"] == rel and ep.meta["video"] == rel["top"]
    assert ep.meta["track_camera"] == "top" and ep.meta["camera"]["name"] == "top"
    assert ep.meta["positions_source"] == "mask" and ep.meta["min_mask_pixels"] == 4
    (row,) = man["episodes"]
    assert row["videos"] == rel and row["video"] == rel["top"]
    assert row["videos_sha256"] == {v: _sha(out / p) for v, p in rel.items()}
    assert row["video_sha256"] == row["videos_sha256"]["top"]
    assert sorted(p.name for p in (out / "videos" / "train").iterdir()) == sorted(
        Path(p).name for p in rel.values()
    )
    assert not (out / ".work").exists() and _frames(out / rel["front"]) == ep.T
    (truth,) = read_ground_truth(out / "train.h5")
    assert truth is not None and np.array_equal(truth.valid, ep.valid)
    # the same episode as the default single-view generation's (labels, physics, positions)
    assert ep.seed is not None
    nominal = rollout(sim_tasks.make_scene("table_setting"), ep.seed, fps=5, image_size=SIZE)
    np.testing.assert_array_equal(ep.world_positions, nominal.world_positions)


def test_resume_checks_every_view(views_ds) -> None:
    out, _ = views_ds
    kw: dict[str, Any] = dict(
        seed=3, n_train=1, n_calib=0, n_test_per_mode=0, image_size=SIZE, fps=5,
        cameras=["top", "front"], resume=True,
    )  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        again = generate_dataset("table_setting", out, **kw)
        assert again["generated"] == 0 and again["reused"] == 1
        (ep,) = load_split(out / "train.h5")
        front = out / ep.meta["videos"]["front"]
        want = _sha(front)
        front.unlink()  # one view lost: the episode is generated again, the same bytes
        redo = generate_dataset("table_setting", out, **kw)
    assert redo["generated"] == 1 and _sha(front) == want


def test_track_camera_in_generation(tmp_path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        s = generate_dataset(
            "table_setting", tmp_path / "d", seed=3, n_train=1, n_calib=0, n_test_per_mode=0,
            image_size=SIZE, fps=5, track_camera="front",
        )  # fmt: skip
    assert not s["video"] and s["perception"] == "projection" and s["track_camera"] == "front"
    (ep,) = load_split(tmp_path / "d" / "train.h5")
    assert not (tmp_path / "d" / "videos").exists() and ep.meta["camera"]["name"] == "front"
    assert ep.seed is not None
    want = rollout(
        sim_tasks.make_scene("table_setting"), ep.seed, fps=5, image_size=SIZE, track_camera="front"
    )
    np.testing.assert_array_equal(ep.positions, want.positions)
    assert ep.meta["positions_source"] == "projection"


def test_default_view_keeps_the_single_view_layout(tmp_path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        generate_dataset(
            "conveyor_sorting", tmp_path / "d", seed=1, n_train=1, n_calib=0,
            n_test_per_mode=0, image_size=SIZE, fps=5, cameras=["main"], track_camera="main",
        )  # fmt: skip
    man = json.loads((tmp_path / "d" / "manifest.json").read_text())
    assert "cameras" not in man["config"] and "videos" not in man["episodes"][0]
    (ep,) = load_split(tmp_path / "d" / "train.h5")
    assert ep.meta["video"] == f"videos/train/{ep.episode_id}.mp4" and "videos" not in ep.meta


def test_cli_unknown_camera_is_one_line(tmp_path, capsys) -> None:
    out = tmp_path / "d"
    rc = cli_main(
        ["generate", "--task", "conveyor_sorting", "--out", str(out), "--cameras", "top,front"]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and "'front'" in err[0]
    assert "available: main, wrist, top" in err[0]
    assert not out.exists()


# ----------------------------------------------------------------------------- LeRobot
def test_lerobot_export_has_one_video_per_view(views_ds, tmp_path) -> None:
    pytest.importorskip("pyarrow")
    from watchdog.formats import read_dataset, write_dataset

    out, _ = views_ds
    eps = load_split(out / "train.h5")
    dst = tmp_path / "lr"
    write_dataset({"train": eps}, dst, "lerobot", video_root=out)
    info = json.loads((dst / "meta" / "info.json").read_text())
    keys = sorted(k for k, ft in info["features"].items() if ft["dtype"] == "video")
    assert keys == ["observation.images.front", "observation.images.top"]  # no extra "main"
    for view in ("top", "front"):
        key = f"observation.images.{view}"
        assert info["features"][key]["shape"] == [*SIZE, 3]
        v = dst / "videos" / key / "chunk-000" / "file-000.mp4"
        assert v.read_bytes() == (out / eps[0].meta["videos"][view]).read_bytes()
    (back,) = read_dataset(dst, "train")
    assert back.digest() == eps[0].digest()
    assert sorted(back.meta["videos"]) == keys
