"""Offscreen rendering: mask centroids vs the pinhole projection, validity, video, colours."""

from __future__ import annotations

import numpy as np
import pytest

import sim_tasks
from sim_tasks import Distractor, PinholeCamera, SceneVariation
from watchdog.core.episode import PLACEHOLDER

SCENE_NAMES = sorted(sim_tasks.SCENES)


class Rendered:
    """One rendered nominal episode with its first and last RGB / entity images kept."""

    def __init__(self, name: str, video_dir) -> None:
        self.scene = sim_tasks.make_scene(name)
        self.frames: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.video = video_dir / f"{name}.mp4"

        def keep(i: int, rgb: np.ndarray, ent: np.ndarray) -> None:
            self.frames[i] = (rgb.copy(), ent.copy())
            self.frames.pop(i - 1, None) if i > 1 else None  # keep frame 0 and the latest

        self.ep = sim_tasks.rollout(
            self.scene, 2, render=True, video_path=self.video, on_frame=keep
        )


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> dict[str, Rendered]:
    d = tmp_path_factory.mktemp("sim_video")
    return {name: Rendered(name, d) for name in SCENE_NAMES}


def test_pinhole_camera_basics() -> None:
    K = np.array([[100.0, 0, 63.5], [0, 100.0, 31.5], [0, 0, 1]])
    cam = PinholeCamera(K, np.eye(3), np.zeros(3), 64, 128)
    uv, vis = cam.project(np.array([[0.0, 0.0, 2.0], [0.1, -0.2, 1.0], [0.0, 0.0, -1.0]]))
    np.testing.assert_allclose(uv[0], (63.5, 31.5))  # optical axis -> principal point
    np.testing.assert_allclose(uv[1], (73.5, 11.5))  # x right, y down
    assert vis.tolist() == [True, True, False]  # behind the camera is not visible


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_positions_are_mask_centroids(rendered, name) -> None:
    ep = rendered[name].ep
    assert ep.meta["positions_source"] == "mask"
    assert ep.valid[0].all() and ep.valid[-1].all()
    assert ep.valid.mean() > 0.97
    assert ep.meta["success"]


@pytest.mark.parametrize("name", SCENE_NAMES)
@pytest.mark.parametrize("which", ["first", "last"])
def test_projected_centre_lands_in_its_mask(rendered, name, which) -> None:
    r = rendered[name]
    ep = r.ep
    i = 0 if which == "first" else ep.T - 1
    _rgb, ent = r.frames[i]
    K = np.asarray(ep.meta["camera"]["K"])
    M = np.asarray(ep.meta["camera"]["world_to_camera"])
    p = ep.world_positions[i] @ M[:3, :3].T + M[:3, 3]  # (C, 3) camera frame
    uv = p[:, :2] / p[:, 2:] * np.diag(K)[:2] + K[:2, 2]  # (C, 2)
    for c, name_c in enumerate(ep.entity_names):
        col, row = np.round(uv[c]).astype(int)
        assert ent[row, col] == c, f"{name_c}: projection {uv[c]} is outside its mask"
    # and the mask centroids sit close to the projected body centres
    err = np.linalg.norm(uv - ep.positions[i], axis=1)
    assert (err[:-1] < 5.0).all(), err  # objects: centre of a near-symmetric shape
    assert err[-1] < 20.0, err  # gripper: palm centre vs palm + fingers + wrist


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_video_has_every_frame(rendered, name) -> None:
    cv2 = pytest.importorskip("cv2")
    r = rendered[name]
    cap = cv2.VideoCapture(str(r.video))
    fps = cap.get(cv2.CAP_PROP_FPS)
    frames = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        frames.append(bgr[:, :, ::-1])
    cap.release()
    assert len(frames) == r.ep.T and frames[0].shape == (256, 256, 3)
    assert fps == pytest.approx(r.ep.fps)
    rgb0 = r.frames[0][0]
    assert np.abs(frames[0].astype(int) - rgb0).mean() < 6  # lossy codec, same picture


EXPECTED_COLOUR = {  # dominant look of each entity's pixels at frame 0
    "plate": lambda m: m.min() > 170,  # white
    "fork": lambda m: m[0] > 150 and m[2] < 90,  # gold
    "glass": lambda m: m[2] > m[0] + 50,  # blue
    "plastic": lambda m: m[1] > m[0] + 20,  # green
    "can": lambda m: m[0] > m[1] + 35,  # red (with a silver top)
    "gripper": lambda m: m.max() < 200,  # dark / grey metal
}


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_entities_recognisable_by_colour(rendered, name) -> None:
    r = rendered[name]
    rgb, ent = r.frames[0]
    for c, ent_name in enumerate(r.ep.entity_names):
        check = EXPECTED_COLOUR.get(ent_name)
        if check is None:
            continue
        mean = rgb[ent == c].reshape(-1, 3).mean(0)
        assert check(mean), f"{ent_name}: mean colour {mean}"


def test_occluded_entities_are_invalid_and_filled(rendered) -> None:
    """A visual-only box above the start region hides the objects until they are placed."""
    occluder = Distractor("occluder", size=(0.12, 0.1, 0.1), pos=(0.15, -0.21, 0.5), collide=False)
    scene = rendered["table_setting"].scene
    ep = sim_tasks.rollout(
        scene, 0, render=True, variation=SceneVariation(distractors=(occluder,)), max_frames=120
    )
    assert ep.T == 120 and ep.meta["truncated"]
    assert not ep.valid[0, :4].any()  # every object starts hidden
    plate = ep.valid[:, 0]
    assert plate[-1] and not plate[0]  # the plate shows up once placed
    first = int(np.argmax(plate))
    # the causal fill: the placeholder before the first sighting (no back-fill from the
    # future), the last valid centroid held through later gaps
    np.testing.assert_array_equal(ep.positions[:first, 0], PLACEHOLDER)
    for t in range(first + 1, ep.T):
        if not ep.valid[t, 0]:
            np.testing.assert_array_equal(ep.positions[t, 0], ep.positions[t - 1, 0])
    # physics is unaffected by a non-colliding distractor
    ref = sim_tasks.rollout(scene, 0, max_frames=120)
    np.testing.assert_array_equal(ep.world_positions, ref.world_positions)


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_rendered_rollout_is_deterministic(rendered, name) -> None:
    scene = rendered[name].scene
    a = sim_tasks.rollout(scene, 4, render=True, max_frames=15)
    b = sim_tasks.rollout(scene, 4, render=True, max_frames=15)
    assert a.T == 15 and a.digest() == b.digest()


def test_shadows_and_other_sizes_render(rendered) -> None:
    scene = rendered["conveyor_sorting"].scene
    ep = sim_tasks.rollout(scene, 0, render=True, image_size=(96, 128), shadows=True, max_frames=3)
    assert ep.image_size == (96, 128) and ep.valid.all()
    assert (ep.positions[..., 0] < 128).all() and (ep.positions[..., 1] < 96).all()
