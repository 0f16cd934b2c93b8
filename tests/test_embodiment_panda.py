"""The Franka Panda embodiment (issue 18): IK, fingers, a nominal rollout, errors (determinism: tests/test_embodiments.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_tasks._gl import mujoco
from sim_tasks.conveyor_sorting import ConveyorSorting
from sim_tasks.embodiments import get_embodiment
from sim_tasks.embodiments.base import subtree_bodies, yaw_of
from sim_tasks.embodiments.panda import (
    BASE_POSES,
    FINGER_STROKE,
    HOME_POSTURE,
    Panda,
    PandaIK,
    _yaw_quat,
)
from sim_tasks.errors import SimError
from sim_tasks.rollout import rollout


@pytest.fixture(scope="module")
def sorting() -> ConveyorSorting:
    return ConveyorSorting(embodiment="panda")


@pytest.fixture(scope="module")
def ik_table() -> PandaIK:
    pos, yaw = BASE_POSES["table_setting"]
    return PandaIK(pos, _yaw_quat(yaw), 1 / 60)


def _palm_pose(ik: PandaIK, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics of ``q`` on a fresh MjData (independent of mink's configuration)."""
    data = mujoco.MjData(ik.model)
    data.qpos[:] = q
    mujoco.mj_kinematics(ik.model, data)
    b = ik.model.body("ik/palm").id
    return data.xpos[b].copy(), data.xmat[b].reshape(3, 3).copy()


@settings(max_examples=12, deadline=None)
@given(
    x=st.floats(-0.25, 0.4),
    y=st.floats(-0.18, 0.2),
    z=st.floats(0.09, 0.3),
    yaw=st.floats(-1.2, 1.2),
)
def test_ik_reaches_reachable_targets(
    ik_table: PandaIK, x: float, y: float, z: float, yaw: float
) -> None:
    """Table workspace targets (objects, goals, hover) are reached to < 1 mm, hand pointing down
    (palm z up) and at the commanded yaw, checked by forward kinematics."""
    ik_table.set_state(HOME_POSTURE)
    ik_table.set_target((x, y, z), yaw)
    q = ik_table.step(300)
    pos, rot = _palm_pose(ik_table, q)
    assert np.linalg.norm(pos - (x, y, z)) < 1e-3
    assert rot[2, 2] > 0.999  # palm z axis up: the fingers point down
    got = math.atan2(rot[1, 0], rot[0, 0]) - ik_table.yaw_offset
    assert abs((got - yaw + math.pi) % (2 * math.pi) - math.pi) < 2e-3
    lo, hi = ik_table.model.jnt_range[:, 0], ik_table.model.jnt_range[:, 1]
    assert np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6)


def test_ik_step_respects_velocity_limits(ik_table: PandaIK) -> None:
    """One control step to a far target moves no joint faster than the Franka's limits."""
    ik_table.set_state(HOME_POSTURE)
    q0 = ik_table.q.copy()
    ik_table.set_target((0.35, -0.15, 0.1), 1.0)
    q1 = ik_table.step()
    speed = np.abs(q1 - q0) / (ik_table.dt * ik_table.iterations)
    assert np.all(speed <= np.array([2.175] * 4 + [2.61] * 3) + 1e-6)
    assert np.linalg.norm(ik_table.error()[:3]) > 0.01  # far target: not there in one step


def test_home_and_fingers_close(sorting: ConveyorSorting) -> None:
    """set_home puts the palm on the home point at rest; the opening command visibly moves the
    finger bodies apart and together."""
    sc = sorting
    sc.reset(np.random.default_rng(3))
    hand = sc.gripper
    home = np.array(sc.make_plan().home)
    assert np.linalg.norm(hand.position - home) < 1e-3
    assert abs(hand.yaw) < 1e-3 and hand.opening < 1e-6
    left, right = sc.model.body("panda/leftfinger").id, sc.model.body("panda/rightfinger").id

    def gap() -> float:
        return float(np.linalg.norm(sc.data.xpos[left] - sc.data.xpos[right]))

    closed_gap = gap()
    for _ in range(40):
        hand.command(home, 0.0, 0.1)
        sc.step()
    assert hand.opening == pytest.approx(0.1, abs=3e-3)
    assert gap() - closed_gap == pytest.approx(0.1, abs=3e-3)
    assert hand.action()[-1] == pytest.approx(0.1)
    for _ in range(40):
        hand.command(home, 0.0, 0.0)
        sc.step()
    assert hand.opening < 2e-3
    assert np.linalg.norm(hand.position - home) < 3e-3  # the arm held the palm meanwhile
    hand.command(home, 0.0, 1.0)  # beyond the stroke: clipped
    assert sc.data.ctrl[hand.finger_act] == pytest.approx(FINGER_STROKE)


def test_nominal_rollout_succeeds_and_records_joint_space(sorting: ConveyorSorting) -> None:
    """Sorting seed 0 on the Panda: both items in their bins; the grasp events happened; the
    robot's action/proprio are 7 joints + gripper."""
    ep = rollout(sorting, 0, embodiment="panda")
    assert sorting.success()
    grasps = [e["obj"] for e in ep.meta["events"] if e["event"] == "grasp"]
    assert sorted(grasps) == ["can", "plastic"]
    hand = sorting.gripper
    assert hand.action().shape == (8,) and hand.proprio().shape == (8,)
    assert len(Panda.action_names) == 8 and len(Panda.proprio_names) == 8
    assert ep.entity_names[-1] == "gripper"


def test_registry_and_unknown_task() -> None:
    """The registry resolves 'panda' lazily; a scene without a base pose is one SimError line."""
    emb = get_embodiment("panda")
    assert isinstance(emb, Panda) and emb.end_effectors == ("gripper",)
    spec = mujoco.MjSpec()
    with pytest.raises(SimError, match="panda") as exc:
        emb.add_to(spec, "no_such_task", ())
    assert "\n" not in str(exc.value)


def test_grasp_weld_follows_palm(sorting: ConveyorSorting) -> None:
    """attach() welds at the current relative pose; the object keeps it while the arm moves
    and turns; release() lets go."""
    sc = sorting
    sc.reset(np.random.default_rng(1))
    hand = sc.gripper
    obj = "can"
    sc.set_free_pose(obj, hand.position - np.array([0.0, 0.0, 0.06]), 0.0)
    mujoco.mj_forward(sc.model, sc.data)
    rel0 = sc.body_pos(obj) - hand.position
    hand.attach(obj)
    home = np.array(hand.position)
    for k in range(60):
        hand.command(home + np.array([0.0, -0.1 * k / 60, 0.05 * k / 60]), 0.3 * k / 60, 0.0)
        sc.step()
    q = sc.data.xquat[hand.palm]
    assert abs(yaw_of(q) - hand.ik.yaw_offset - 0.3) < 0.05
    rel = sc.body_pos(obj) - hand.position
    assert np.linalg.norm(rel) == pytest.approx(np.linalg.norm(rel0), abs=3e-3)
    assert hand.release() == obj and hand.holding is None
    assert not sc.data.eq_active[hand.weld[obj]]


def test_gripper_mask_is_hand_and_fingers_not_arm(sorting: ConveyorSorting) -> None:
    """The gripper entity's mask bodies (entity_root_bodies subtrees) are the hand, the fingers
    and the palm; the arm links are not in it (they render as occluders)."""
    m = sorting.model
    (root,) = sorting.gripper.entity_root_bodies
    names = {m.body(b).name for b in subtree_bodies(m, root)}
    assert names == {"panda/hand", "panda/leftfinger", "panda/rightfinger", "panda/palm"}
    visible = [g for g in range(m.ngeom) if m.geom_group[g] < 3]
    owners = {m.body(int(m.geom_bodyid[g])).name for g in visible}
    assert {f"panda/link{i}" for i in range(8)} <= owners  # the arm is drawn
    assert sorting.entity_bodies[-1] == m.body("panda/palm").id
