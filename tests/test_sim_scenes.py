"""Scenes, registry, determinism and nominal success of the MuJoCo testbed (physics only)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import sim_tasks
from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, UnknownNameError, WatchdogError

SCENE_NAMES = sorted(sim_tasks.SCENES)


@pytest.fixture(scope="module")
def scenes() -> dict[str, sim_tasks.Scene]:
    return {name: sim_tasks.make_scene(name) for name in SCENE_NAMES}


@pytest.fixture(scope="module")
def nominal(scenes) -> dict[str, list[Episode]]:
    """Ten physics-only nominal episodes per scene (seeds 0..9)."""
    return {name: [sim_tasks.rollout(s, seed) for seed in range(10)] for name, s in scenes.items()}


def test_registry_and_unknown_name() -> None:
    assert set(sim_tasks.SCENES) == {"table_setting", "conveyor_sorting"}
    with pytest.raises(UnknownNameError) as err:
        sim_tasks.make_scene("kitchen")
    msg = str(err.value)
    assert "kitchen" in msg and "table_setting" in msg and "\n" not in msg


def test_entities_and_classes(scenes) -> None:
    ts, cs = scenes["table_setting"], scenes["conveyor_sorting"]
    assert ts.entity_names == ("plate", "fork", "knife", "glass", "gripper")
    assert cs.entity_names == ("plastic", "can", "gripper")
    for s in (ts, cs):
        assert len(s.entity_classes) == len(s.entity_names)
        assert max(s.entity_classes) < len(s.class_names)
        assert s.class_names[s.entity_classes[-1]] == "gripper"


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_episode_fields(nominal, name) -> None:
    ep = nominal[name][0]
    T, C = ep.T, ep.C
    assert ep.task == name and ep.failure == "nominal" and ep.onset_step is None
    assert ep.positions.shape == (T, C, 2) and ep.valid.shape == (T, C)
    assert ep.world_positions is not None and ep.world_positions.shape == (T, C, 3)
    assert ep.actions is not None and ep.actions.shape == (T, 5)
    assert ep.proprio is not None and ep.proprio.shape == (T, 6)
    assert ep.meta["positions_source"] == "projection"
    assert ep.fps == sim_tasks.SCENES[name].default_fps
    json.dumps(ep.meta)  # JSON-serialisable
    cam = ep.meta["camera"]
    assert np.asarray(cam["K"]).shape == (3, 3) and np.asarray(cam["world_to_camera"]).shape == (
        4,
        4,
    )
    assert set(ep.meta["params"]) >= {"start", "speed"}
    # nominal episodes keep every entity in view
    assert ep.valid.all()
    assert ((ep.positions >= 0) & (ep.positions <= 255)).all()


def test_episode_lengths(nominal) -> None:
    ts = [e.T / e.fps for e in nominal["table_setting"]]
    cs = [e.T / e.fps for e in nominal["conveyor_sorting"]]
    assert 15 < min(ts) and max(ts) < 40, ts
    assert 7 < min(cs) and max(cs) < 16, cs
    assert not any(
        e.meta["truncated"] for e in nominal["table_setting"] + nominal["conveyor_sorting"]
    )


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_same_seed_is_bit_identical(scenes, nominal, name) -> None:
    again = sim_tasks.rollout(scenes[name], 3)
    ref = nominal[name][3]
    assert again.digest() == ref.digest()
    for field in ("positions", "valid", "world_positions", "actions", "proprio"):
        np.testing.assert_array_equal(getattr(again, field), getattr(ref, field))
    assert again.meta == ref.meta


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_fresh_scene_instance_is_identical(nominal, name) -> None:
    """A new scene object (a new process would build one) gives the same episode."""
    ep = sim_tasks.rollout(sim_tasks.make_scene(name), 5)
    assert ep.digest() == nominal[name][5].digest()


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_different_seeds_differ(nominal, name) -> None:
    firsts = [e.world_positions[0, :-1] for e in nominal[name]]  # objects' initial positions
    for i in range(len(firsts)):
        for j in range(i + 1, len(firsts)):
            assert np.abs(firsts[i] - firsts[j]).max() > 1e-3
    speeds = {e.meta["params"]["speed"] for e in nominal[name]}
    assert len(speeds) == len(nominal[name])


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_nominal_success(nominal, name) -> None:
    eps = nominal[name]
    rate = np.mean([e.meta["success"] for e in eps])
    assert rate >= 0.9, [e.meta["success_breakdown"] for e in eps]
    for e in eps:
        grasps = [ev["obj"] for ev in e.meta["events"] if ev["event"] == "grasp"]
        assert grasps == [t["obj"] for t in e.meta["plan"]["tasks"]]


def test_table_setting_relations_hold_under_shift(nominal) -> None:
    """Absolute targets move with the workspace shift; relations to the plate stay fixed."""
    rel = []
    for e in nominal["table_setting"]:
        w = e.world_positions[-1]
        rel.append(w[1:4, :2] - w[0, :2])  # fork, knife, glass relative to the plate
    rel = np.asarray(rel)
    plate_final = np.asarray([e.world_positions[-1, 0, :2] for e in nominal["table_setting"]])
    assert plate_final.std(0).min() > 0.01  # absolute positions vary (shift)
    assert rel.std(0).max() < 0.01  # relations hold (placement noise only)
    assert (rel[:, 0, 0] < -0.08).all() and (rel[:, 1, 0] > 0.08).all()  # fork left, knife right
    assert (rel[:, 2, 0] > 0.08).all() and (rel[:, 2, 1] > 0.08).all()  # glass top-right


def test_sorting_items_move_on_the_belt(nominal) -> None:
    for e in nominal["conveyor_sorting"]:
        w = e.world_positions
        v = e.meta["params"]["belt_speed"]
        dx = w[int(e.fps * 0.5), :2, 0] - w[0, :2, 0]  # first 0.5 s, before any pick
        np.testing.assert_allclose(dx, v * 0.5, rtol=0.1)


def test_bad_inputs_raise_one_line_errors(scenes) -> None:
    s = scenes["table_setting"]
    for kwargs in ({"fps": 0}, {"fps": 1000}, {"image_size": (0, 10)}, {"video_path": "x.mp4"}):
        with pytest.raises(ConfigError) as err:
            sim_tasks.rollout(s, 0, **kwargs)
        assert "\n" not in str(err.value)


def test_import_watchdog_does_not_import_mujoco() -> None:
    code = "import sys, watchdog; assert 'mujoco' not in sys.modules, 'mujoco imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_bad_mujoco_gl_is_a_clear_error() -> None:
    code = "import sim_tasks"
    env = {"MUJOCO_GL": "bogus", "PATH": "/usr/bin:/bin"}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert r.returncode != 0
    assert "MUJOCO_GL" in r.stderr.strip().splitlines()[-1]
    assert issubclass(sim_tasks.SimError, WatchdogError)


def test_no_gl_backend_fails_only_when_rendering() -> None:
    code = (
        "import sim_tasks\n"
        "s = sim_tasks.make_scene('conveyor_sorting')\n"
        "assert sim_tasks.rollout(s, 0, max_frames=3).T == 3\n"
        "try:\n"
        "    sim_tasks.rollout(s, 0, render=True, max_frames=3)\n"
        "except sim_tasks.SimError as e:\n"
        "    print(e)\n"
    )
    env = {"MUJOCO_GL": "disable", "PATH": "/usr/bin:/bin"}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    (line,) = r.stdout.strip().splitlines()
    assert "MUJOCO_GL" in line and "offscreen rendering is unavailable" in line
