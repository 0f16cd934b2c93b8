"""Domain randomisation as named benign variations (issue 18 item 5).

For every new variation on both tasks (gripper embodiment): the scene compiles; the episode
passes the task check; where physics is untouched its ground truth is bit-identical to the
nominal twin's (image-plane tracks differ only for ``camera_pose``); ``object_size`` changes the
physics but the task still succeeds and the fingers close on the scaled objects; the same seed
gives the same episode and params; bad options are one-line ConfigErrors; one rendered frame
per variation shows the pixels change where they should. The model edits are cross-checked
against the compiled MuJoCo model and the project's own camera model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import failure_injectors as fi
import sim_tasks
from failure_injectors.camera_pose import in_view, points_of_interest
from failure_injectors.edits import orbit_light, rolled_look_at
from failure_injectors.light_direction import LUMA
from failure_injectors.object_size import body_extent_x
from sim_tasks import PinholeCamera, rollout, scene_rng
from sim_tasks._gl import mujoco
from watchdog.core.errors import ConfigError

NEW = (
    "object_color",
    "object_size",
    "table_texture",
    "light_direction",
    "camera_pose",
    "background",
)
VISUAL = tuple(m for m in NEW if m != "object_size")
PHYSICAL = ("world_positions", "actions", "proprio")
IMAGE = ("positions", "valid")
SEED = 3
CASES = [(t, m) for t in fi.TASKS for m in NEW]
IDS = [f"{t}-{m}" for t, m in CASES]


@pytest.fixture(scope="module")
def twins() -> dict[str, object]:
    """The plain nominal episode of SEED per task."""
    return {task: fi.make_episode(task, SEED) for task in fi.TASKS}


@pytest.fixture(scope="module")
def made() -> dict[tuple[str, str], object]:
    """One checked benign episode per task x new variation (make_episode verifies the labels)."""
    return {(t, m): fi.make_episode(t, SEED, benign=(m,)) for t, m in CASES}


def _draw(task: str, mode: str, seed: int = SEED):
    """(scene built with the variation, params, base scene reset to ``seed``)."""
    base = fi.get_scene(task)
    inj = fi.make_injector(mode, task)
    base.reset(scene_rng(seed))
    params = inj.sample(fi.injector_rng(seed, mode), base, base.make_plan())
    return base.with_variation(inj.hooks(params).variation), params, base


# ------------------------------------------------------------------ registry
def test_registry_keeps_the_default_and_appends_the_new_opt_in() -> None:
    assert tuple(fi.BENIGN)[:3] == fi.DEFAULT_BENIGN == ("distractor", "camera_shift", "lighting")
    assert tuple(fi.BENIGN)[3:] == NEW
    for task in fi.TASKS:
        # the default list (datasets generated without naming benign modes) is unchanged
        assert fi.benign_modes(task) == fi.DEFAULT_BENIGN
        assert fi.benign_modes(task, opt_in=True) == (*fi.DEFAULT_BENIGN, *NEW)
        assert fi.check_modes(task, ["background", "object_color"], "benign") == [
            "background",
            "object_color",
        ]
        for mode in NEW:
            inj = fi.make_injector(mode, task)
            assert isinstance(inj, fi.Injector) and inj.kind == "benign" and inj.affected({}) == []
    assert [m for m in NEW if fi.BENIGN[m].changes_physics] == ["object_size"]


@pytest.mark.parametrize(
    ("mode", "options", "needle"),
    [
        ("object_color", {"saturation": (0.5, 2.0)}, "object_color.saturation"),
        ("object_color", {"min_change": "big"}, "object_color.min_change"),
        ("object_size", {"scale": (0.2, 1.1)}, "object_size.scale"),
        ("object_size", {"fit_margin": -0.01}, "object_size.fit_margin"),
        ("table_texture", {"textures": ("marble",)}, "table_texture.textures"),
        ("table_texture", {"repeat": (5, 1)}, "table_texture.repeat"),
        ("light_direction", {"tilt": (0.1, 3.0)}, "light_direction.tilt"),
        ("light_direction", {"warmth": "x"}, "light_direction.warmth"),
        ("camera_pose", {"azimuth": (0.1, float("nan"))}, "camera_pose.azimuth"),
        ("camera_pose", {"margin": 0.9}, "camera_pose.margin"),
        ("background", {"textures": ()}, "background.textures"),
        ("background", {"colour": 1}, "unknown option"),
    ],
)
def test_bad_options_are_one_line_config_errors(mode, options, needle) -> None:
    with pytest.raises(ConfigError) as err:
        fi.make_injector(mode, "table_setting", **options)
    assert needle in str(err.value) and "\n" not in str(err.value)


# ------------------------------------------------------------------ labels and ground truth
@pytest.mark.parametrize(("task", "mode"), CASES, ids=IDS)
def test_benign_episode_passes_the_task_check(made, task, mode) -> None:
    ep = made[(task, mode)]
    assert ep.meta["outcome"]["task_success"] and not ep.is_failure
    assert ep.benign == (mode,) and not ep.labels.any() and ep.meta["injection"] is None
    assert set(ep.meta["benign_params"]) == {mode}


@pytest.mark.parametrize(("task", "mode"), [c for c in CASES if c[1] in VISUAL])
def test_visual_variation_keeps_the_twins_ground_truth(made, twins, task, mode) -> None:
    ep, twin = made[(task, mode)], twins[task]
    for field in PHYSICAL:  # world frame, actions, proprio: bit-identical
        assert np.array_equal(getattr(ep, field), getattr(twin, field)), field
    same_image = all(np.array_equal(getattr(ep, f), getattr(twin, f)) for f in IMAGE)
    # image-plane tracks move only when the camera does
    assert same_image == (mode != "camera_pose")


def test_camera_pose_moves_the_image_tracks_and_keeps_the_workspace_in_view(made, twins) -> None:
    for task in fi.TASKS:
        ep, twin = made[(task, "camera_pose")], twins[task]
        shift = np.linalg.norm(ep.positions - twin.positions, axis=-1)  # (T, C) pixels
        assert np.median(shift) > 5.0  # a real pose change, larger than camera_shift's
        assert ep.valid.mean() >= twin.valid.mean() - 0.02
        assert ep.valid[0].all()  # every entity in view at the start


def test_camera_pose_keeps_the_points_of_interest_in_the_rendered_view() -> None:
    # the drawn pose, compiled into the model, seen through the project's PinholeCamera
    for task in fi.TASKS:
        margin = fi.make_injector("camera_pose", task).config["margin"]
        for seed in range(4):
            scene, params, base = _draw(task, "camera_pose", seed)
            scene.reset(scene_rng(seed))
            W = 256
            cam = PinholeCamera.from_mujoco(scene.model, scene.data, scene.camera_name, W, W)
            uv, visible = cam.project(points_of_interest(base, base.make_plan()))
            edge = margin * W - 1.0  # pixel centres vs the image border
            assert visible.all() and (uv >= edge).all() and (uv <= W - 1 - edge).all()
            cid = scene.model.camera(scene.camera_name).id
            assert np.allclose(scene.model.cam_pos[cid], params["eye"])
            # rotational: the viewing axis turned by several degrees from the nominal one
            ax0 = np.asarray(base.model.cam_mat0[cid]).reshape(3, 3)[:, 2]
            ax1 = np.asarray(scene.model.cam_mat0[cid]).reshape(3, 3)[:, 2]
            assert math.degrees(math.acos(np.clip(ax0 @ ax1, -1, 1))) > 3.0


def test_in_view_agrees_with_the_pinhole_projection() -> None:
    # the injector's visibility test vs PinholeCamera's projection, on random poses and points
    rng = np.random.default_rng(0)
    W, margin, fovy = 200, 0.05, 45.0
    f = 0.5 * W / math.tan(math.radians(fovy) / 2)
    K = np.array([[f, 0.0, (W - 1) / 2], [0.0, f, (W - 1) / 2], [0.0, 0.0, 1.0]])
    decisions = []
    for _ in range(200):
        eye = rng.uniform(-0.3, 0.3, 3) + np.array([0.0, -0.4, 1.0])
        quat = rolled_look_at(eye, rng.uniform(-0.1, 0.1, 3), float(rng.uniform(-0.5, 0.5)))
        pts = rng.uniform([-0.5, -0.4, 0.0], [0.5, 0.5, 0.1], size=(3, 3))
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, quat)
        R = (mat.reshape(3, 3) * np.array([1.0, -1.0, -1.0])).T
        uv, visible = PinholeCamera(K, R, -R @ eye, W, W).project(pts)
        lo, hi = margin * W - 0.5, W - 0.5 - margin * W  # the box in pixel-edge coordinates
        inside = bool(visible.all() and ((uv >= lo) & (uv <= hi)).all())
        assert in_view(eye, quat, fovy, pts, margin) == inside
        decisions.append(inside)
    assert 0.1 < np.mean(decisions) < 0.9  # both outcomes exercised


def test_camera_pose_margin_the_scene_cannot_keep_is_a_config_error() -> None:
    inj = fi.make_injector("camera_pose", "conveyor_sorting", margin=0.3)
    scene = fi.get_scene("conveyor_sorting")
    scene.reset(scene_rng(0))
    with pytest.raises(ConfigError, match=r"camera_pose\.margin") as err:
        inj.sample(fi.injector_rng(0, "camera_pose"), scene, scene.make_plan())
    assert "\n" not in str(err.value)


def test_light_direction_turns_the_light_about_its_aim_point() -> None:
    for task in fi.TASKS:
        scene, p, base = _draw(task, "light_direction")
        m0, m1 = base.model, scene.model
        pos0, dir0 = m0.light_pos[0], m0.light_dir[0] / np.linalg.norm(m0.light_dir[0])
        pos1, dir1 = m1.light_pos[0], m1.light_dir[0] / np.linalg.norm(m1.light_dir[0])

        def aim(pos, d, z=p["aim_z"]):
            return pos + d * (z - pos[2]) / d[2]

        assert np.allclose(aim(pos0, dir0), aim(pos1, dir1), atol=1e-9)  # same spot
        assert np.isclose(
            np.linalg.norm(pos1 - aim(pos1, dir1)), np.linalg.norm(pos0 - aim(pos0, dir0))
        )
        assert math.degrees(math.acos(dir0 @ dir1)) > 5.0
        # elevation lowered by the drawn tilt (clipped at 20 deg)
        el0, el1 = math.asin(-dir0[2]), math.asin(-dir1[2])
        assert np.isclose(el0 - el1, p["tilt"]) or np.isclose(el1, math.radians(20.0))
        # brightness kept on the surface: luminance x sin(elevation) unchanged (below clipping)
        lum0, lum1 = LUMA @ m0.light_diffuse[0], LUMA @ m1.light_diffuse[0]
        if (m1.light_diffuse[0] < 1.0).all():
            assert np.isclose(lum1 * math.sin(el1), lum0 * math.sin(el0), rtol=1e-6)
        rgb = m1.light_diffuse[0] / m0.light_diffuse[0]
        assert abs(rgb[0] - rgb[2]) > 0.2  # a warm or cool cast, not a grey scale


def test_orbit_light_rejects_a_light_that_does_not_point_down() -> None:
    with pytest.raises(sim_tasks.SimError, match="does not point down"):
        orbit_light([0, 0, 1], [1, 0, 0], 0.1, 0.1, 0.0)


# ------------------------------------------------------------------ object size
def test_object_size_scales_about_the_resting_point() -> None:
    for task in fi.TASKS:
        scene, p, base = _draw(task, "object_size")
        for obj, s in p["scale"].items():
            lo, hi = fi.make_injector("object_size", task).config["scale"]
            assert lo <= s <= hi
            assert np.isclose(body_extent_x(scene.model, obj), s * body_extent_x(base.model, obj))
            b0, b1 = base.model.body(obj).id, scene.model.body(obj).id
            assert np.isclose(scene.model.body_mass[b1], s**3 * base.model.body_mass[b0])
        # the scaled objects start resting where the nominal ones do: same start state
        scene.reset(scene_rng(SEED))
        for _ in range(30):
            scene.step()
        for obj in p["scale"]:
            assert abs(scene.body_pos(obj)[2] - base.body_pos(obj)[2]) < 2e-3, obj


def test_object_size_caps_the_plate_to_the_finger_opening() -> None:
    inj = fi.make_injector("object_size", "table_setting", scale=(1.3, 1.4))
    base = fi.get_scene("table_setting")
    base.reset(scene_rng(0))
    plan = base.make_plan()
    caps = inj.caps(base, plan)
    p = inj.sample(fi.injector_rng(0, "object_size"), base, plan)
    opening = {t.obj: t.open_width for t in plan.tasks}
    for obj, s in p["scale"].items():
        assert s <= caps[obj] + 1e-12
        width = s * body_extent_x(base.model, obj)
        assert width <= opening[obj] - 2 * inj.config["fit_margin"] + 1e-9
    assert 1.05 < caps["plate"] < 1.2  # the plate is the tight one


@pytest.mark.parametrize("task", fi.TASKS)
def test_object_size_task_succeeds_and_the_fingers_close_on_the_scaled_objects(task) -> None:
    for seed in (3, 4, 5):
        ep = fi.make_episode(task, seed, benign=("object_size",))
        nom = fi.make_episode(task, seed)
        assert ep.meta["outcome"]["task_success"]
        assert not np.array_equal(ep.world_positions, nom.world_positions)  # physics did change
        scale = ep.meta["benign_params"]["object_size"]["scale"]

        def held_opening(e, obj):
            f = next(
                x["frame"] for x in e.meta["events"] if x["event"] == "grasp" and x["obj"] == obj
            )
            return float(np.median(e.proprio[f + 1 : f + 6, 4]))  # finger gap while lifting

        for obj, s in scale.items():
            ratio = held_opening(ep, obj) / held_opening(nom, obj)
            assert abs(ratio - s) < 0.06, (seed, obj, s, ratio)


def test_object_size_combines_with_a_failure() -> None:
    # the failure's twin is the scaled scene itself: the onset is the failure's, not the scaling's
    ep = fi.make_episode("conveyor_sorting", SEED, "wrong_bin", benign=("object_size",))
    plain = fi.make_episode("conveyor_sorting", SEED, "wrong_bin")
    assert ep.failure == "wrong_bin" and not ep.meta["outcome"]["task_success"]
    assert ep.onset_step is not None and ep.onset_step > 0
    assert abs(ep.onset_step - plain.onset_step) <= 0.1 * ep.T


# ------------------------------------------------------------------ determinism
@pytest.mark.parametrize(("task", "mode"), CASES, ids=IDS)
def test_same_seed_same_episode(made, task, mode) -> None:
    again = fi.make_episode(task, SEED, benign=(mode,), check=False)
    assert again.digest() == made[(task, mode)].digest()
    assert again.meta["benign_params"] == made[(task, mode)].meta["benign_params"]
    plan = _plan(task, SEED)
    other = fi.make_injector(mode, task).sample(
        fi.injector_rng(SEED + 1, mode), fi.get_scene(task), plan
    )
    assert other != made[(task, mode)].meta["benign_params"][mode]  # params come from the seed


def _plan(task: str, seed: int):
    scene = fi.get_scene(task)
    scene.reset(scene_rng(seed))
    return scene.make_plan()


# ------------------------------------------------------------------ pixels
def _frame(scene, seed: int, size: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """The first rendered frame's (H, W, 3) float RGB and (H, W) entity image."""
    out: dict[str, np.ndarray] = {}

    def keep(i: int, rgb: np.ndarray, ent: np.ndarray) -> None:
        out["rgb"], out["ent"] = rgb.astype(float), ent.copy()

    rollout(scene, seed, render=True, image_size=(size, size), max_frames=1, on_frame=keep)
    return out["rgb"], out["ent"]


# where each variation must change the pixels: objects, the rest, or anywhere
_WHERE = {
    "object_color": "objects",
    "object_size": "objects",
    "table_texture": "rest",
    "light_direction": "all",
    "camera_pose": "all",
    "background": "rest",
}


@pytest.mark.parametrize(("task", "mode"), CASES, ids=IDS)
def test_one_rendered_frame_shows_the_variation(task, mode) -> None:
    scene, _, base = _draw(task, mode)
    size = 96 if mode == "object_size" else 48  # a few % of size: needs more pixels to show
    rgb0, ent0 = _frame(base, SEED, size)
    rgb1, ent1 = _frame(scene, SEED, size)
    again, _ = _frame(scene, SEED, size)
    assert np.array_equal(rgb1, again)  # rendering is deterministic too
    diff = np.abs(rgb1 - rgb0).sum(-1)  # (H, W)
    objects = (ent0 >= 0) & (ent0 < len(base.objects)) & (ent1 == ent0)
    rest = (ent0 < 0) & (ent1 < 0)
    if mode == "object_size":  # same colours, other masks
        assert (ent1 != ent0).sum() >= 3
    elif _WHERE[mode] == "objects":
        assert diff[objects].mean() > 30.0
        gripper = (ent0 == len(base.objects)) & (ent1 == ent0)
        assert diff[gripper].mean() < 1.0  # the gripper keeps its colours
    elif _WHERE[mode] == "rest":
        assert diff[rest].mean() > 10.0
        assert diff[objects].mean() < diff[rest].mean()
    else:
        assert diff.mean() > 5.0
    if mode in ("object_color", "table_texture", "light_direction", "background"):
        assert np.array_equal(ent1, ent0)  # same geometry in the image: same masks
