"""The bimanual ALOHA embodiment (issue 18): IK per arm, arm choice, fingers, a rollout (determinism: tests/test_embodiments.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import failure_injectors as fi
from sim_tasks._gl import mujoco
from sim_tasks.conveyor_sorting import BELT_HALF, ConveyorSorting
from sim_tasks.embodiments import get_embodiment
from sim_tasks.embodiments.aloha import (
    BASES,
    FINGER_MAX,
    FINGER_MIN,
    FINGER_OFFSET,
    Aloha,
    AlohaHand,
    ArmIK,
    _flip,
    belt_velocity,
    best_arm,
    home_position,
    home_yaw,
    opening_to_finger,
    predict_picks,
)
from sim_tasks.embodiments.base import yaw_of
from sim_tasks.embodiments.ik import yaw_down_rotation
from sim_tasks.errors import SimError
from sim_tasks.plan import PickPlace, Plan
from sim_tasks.rollout import StepContext, rollout, scene_rng
from sim_tasks.table_setting import TableSetting
from watchdog.core.episode import Episode

pytest.importorskip("mink")


@pytest.fixture(scope="module")
def table() -> TableSetting:
    return TableSetting(embodiment="aloha")


@pytest.fixture(scope="module")
def iks() -> dict[str, ArmIK]:
    return {s: ArmIK(s, BASES["table_setting"][s], 1 / 60) for s in ("left", "right")}


def _fk(ik: ArmIK, q: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics on a fresh MjData (independent of mink's configuration)."""
    data = mujoco.MjData(ik.model)
    data.qpos[:] = q
    mujoco.mj_kinematics(ik.model, data)
    b = ik.model.body(f"{side}_gripper").id
    return data.xpos[b].copy(), data.xmat[b].reshape(3, 3).copy()


@settings(max_examples=10, deadline=None)
@given(
    side=st.sampled_from(["left", "right"]),
    fx=st.floats(0.15, 0.40),
    fy=st.floats(-0.15, 0.15),
    z=st.floats(0.09, 0.25),
    yaw=st.floats(-1.0, 1.0),
)
def test_ik_reaches_reachable_targets(
    iks: dict[str, ArmIK], side: str, fx: float, fy: float, z: float, yaw: float
) -> None:
    """Targets in front of each arm (0.15-0.40 m ahead of its base, table to hover height) are
    reached to < 1 mm, gripper pointing down at the commanded yaw, by following a straight path
    from home with the velocity-limited per-step IK (as in a rollout), checked by forward
    kinematics."""
    ik = iks[side]
    bx, by, _, byaw = BASES["table_setting"][side]
    c, s = math.cos(byaw), math.sin(byaw)
    target = np.array([bx + c * fx - s * fy, by + s * fx + c * fy, z])
    p0, _ = _fk(ik, ik.home, side)
    q = ik.home.copy()
    for k in range(150):
        q = ik.solve_yaw(q, p0 + min(1.0, (k + 1) / 100) * (target - p0), yaw)
    pos, rot = _fk(ik, q, side)
    assert np.linalg.norm(pos - target) < 1e-3
    assert rot[2, 2] > 0.999  # end-effector z up: gripper pointing down
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.ravel())
    assert abs(math.remainder(yaw_of(quat) - yaw, 2 * math.pi)) < 1e-2


def test_ik_step_respects_velocity_limit(iks: dict[str, ArmIK]) -> None:
    """One control step moves no joint faster than the IK's velocity limit, however far the
    target."""
    ik = iks["right"]
    q = ik.solve_yaw(ik.home, (-0.3, -0.2, 0.1), 0.5)
    assert np.max(np.abs(q - ik.home)) <= 3.0 / 60 + 1e-6
    assert np.any(np.abs(q - ik.home) > 1e-4)  # it does move


def test_best_arm_picks_the_nearer_arm() -> None:
    """A hand-built layout: the arm whose base is nearer to both ends of the move wins; the
    decisive distance is the farther end (start near one arm, target near the other)."""
    bases = {"left": (-0.3, 0.3, 0.0, 0.0), "right": (0.3, 0.3, 0.0, 0.0)}
    assert best_arm(bases, (0.25, 0.1, 0.0), (0.2, 0.0, 0.0)) == "right"
    assert best_arm(bases, (-0.25, 0.1, 0.0), (-0.2, 0.0, 0.0)) == "left"
    # start near the right arm but target far on the left: the left arm stretches less overall
    assert best_arm(bases, (0.05, 0.2, 0.0), (-0.5, 0.0, 0.0)) == "left"


def test_assign_arms_fills_every_task(table: TableSetting) -> None:
    """make_plan gives every task an arm (an end-effector name) chosen by best_arm from the
    object's start and its target; a task that already names an arm keeps it."""
    table.reset(scene_rng(0))
    plan = table.make_plan()
    hand = table.gripper
    assert isinstance(hand, AlohaHand)
    for task in plan.tasks:
        want = best_arm(hand.bases, table.body_pos(task.obj), task.target)
        assert task.arm == f"{want}_gripper"
    fixed = Plan([PickPlace("fork", (0.0, 0.0, 0.004), arm="left_gripper")], (0, 0, 0.2), 0.2)
    assert Aloha().assign_arms(fixed, table).tasks[0].arm == "left_gripper"


def test_use_switches_arm_and_refuses_unknown(table: TableSetting) -> None:
    """use() drives another end effector (position, entity bodies); an unknown arm is a SimError."""
    table.reset(scene_rng(0))
    hand = table.gripper
    hand.use("left_gripper")
    left = np.array(hand.position)
    hand.use("right_gripper")
    right = np.array(hand.position)
    assert left[0] < 0 < right[0]  # the left arm's gripper is on the left
    assert hand.entity_bodies == (hand.arms["left"].ee, hand.arms["right"].ee)
    with pytest.raises(SimError, match="arm must be one of"):
        hand.use("middle_gripper")


def test_fingers_close_and_open(table: TableSetting) -> None:
    """The opening command drives the gripper actuator: the measured pad gap follows it (open to
    the plate's width, closed to the slide's minimum); the right finger mirrors the left."""
    table.reset(scene_rng(0))
    hand = table.gripper
    hand.use("right_gripper")
    pos = np.array(hand.position)
    for opening, want in ((0.14, 0.14), (0.0, 2 * FINGER_MIN - FINGER_OFFSET)):
        for _ in range(60):
            hand.command(pos, 0.0, opening)
            table.step()
        assert hand.opening == pytest.approx(want, abs=2e-3)
        arm = hand.arms["right"]
        assert table.data.qpos[arm.finger_qpos_r] == pytest.approx(
            -table.data.qpos[arm.finger_qpos], abs=1e-3
        )
    assert opening_to_finger(1.0) == FINGER_MAX and opening_to_finger(-1.0) == FINGER_MIN


def test_nominal_rollout_succeeds_in_joint_space(table: TableSetting) -> None:
    """Table setting seed 0 on ALOHA: every object at its goal, four grasps, 14-D joint actions
    and proprio, two end-effector entities."""
    ep = rollout(table, 0)
    assert table.success()
    grasps = [e["obj"] for e in ep.meta["events"] if e["event"] == "grasp"]
    assert sorted(grasps) == ["fork", "glass", "knife", "plate"]
    hand = table.gripper
    assert hand.action().shape == (14,) and hand.proprio().shape == (14,)
    assert len(Aloha.action_names) == 14 and len(Aloha.proprio_names) == 14
    assert ep.entity_names[-2:] == ("left_gripper", "right_gripper")


def test_registry_and_unknown_task() -> None:
    """'aloha' resolves lazily with two end effectors and a set-up for both tasks; a task
    without base poses is one line."""
    emb = get_embodiment("aloha")
    assert isinstance(emb, Aloha)
    assert emb.end_effectors == ("left_gripper", "right_gripper")
    assert set(emb.tasks) == {"table_setting", "conveyor_sorting"}
    with pytest.raises(SimError, match="aloha"):
        emb.add_to(mujoco.MjSpec(), "no_such_task", ())


@pytest.mark.parametrize("side", ["left", "right"])
def test_ik_joints_put_the_gripper_on_target_in_the_scene_model(
    table: TableSetting, side: str
) -> None:
    """Cross-check of the IK's kinematic copy against MuJoCo's forward kinematics of the scene
    model (arms attached, with meshes and fingers): the same joints put the scene's end-effector
    body on the target."""
    table.reset(scene_rng(0))
    hand = table.gripper
    arm = hand.arms[side]
    target = np.array(hand.arms[side].ik.home_pos) + np.array([0.05, -0.12, -0.1])
    q = arm.ik.converge(arm.ik.home, target, yaw_down_rotation(0.3), tol=1e-5)
    d = table.data
    d.qpos[arm.qpos] = q
    mujoco.mj_kinematics(table.model, d)
    np.testing.assert_allclose(d.xpos[arm.ee], target, atol=1e-3)
    assert abs(math.remainder(yaw_of(d.xquat[arm.ee]) - 0.3, 2 * math.pi)) < 1e-2


def test_flip_keeps_the_wrist_near_its_natural_angle() -> None:
    """_flip turns the gripper by pi when the commanded yaw is more than 110 degrees from the
    natural one over the target (base-to-target direction + pi/2), keeps its choice inside the
    20 degree hysteresis band, and never decides within 0.2 m of the base."""
    base = (0.0, 0.0, 0.0, 0.0)
    far = (0.0, -0.4, 0.1)  # straight ahead at -y: natural yaw = -pi/2 + pi/2 = 0
    assert _flip(base, far, 0.0, False) is False
    assert _flip(base, far, math.pi, False) is True  # yaw pi is the same grasp turned back
    assert _flip(base, far, math.radians(120), False) is True
    assert _flip(base, far, math.radians(100), False) is False  # inside the band: no change
    assert _flip(base, far, math.radians(100), True) is True  # ... either way
    assert _flip(base, (0.05, -0.1, 0.3), math.pi, False) is False  # near the base


def test_drop_failure_is_exact_on_aloha() -> None:
    """A drop (the controller lets go mid-carry, through the holding arm's weld) on ALOHA passes
    make_episode's checks: identical to the nominal twin before the onset, the task check
    failing after, the label starting at the onset."""
    ep = fi.make_episode("table_setting", 0, failure="drop", embodiment="aloha")
    assert ep.failure == "drop" and ep.onset_step is not None
    assert ep.labels[: ep.onset_step].sum() == 0 and ep.labels[ep.onset_step :].all()
    assert not ep.meta["success"]


# ----------------------------------------------------------------------------- conveyor sorting
@pytest.fixture(scope="module")
def conveyor() -> ConveyorSorting:
    return ConveyorSorting(embodiment="aloha")


def _rollout_with_grasps(
    scene: ConveyorSorting, seed: int
) -> tuple[Episode, dict[str, tuple[str, np.ndarray]], list[tuple[np.ndarray, np.ndarray]]]:
    """A rollout, with per grasped object (the arm holding it, (3,) its position at the grasp),
    and per control step the (idle, active) end effectors' positions (3,)."""
    grasps: dict[str, tuple[str, np.ndarray]] = {}
    ees: list[tuple[np.ndarray, np.ndarray]] = []

    def record(step: int, ctx: StepContext) -> None:
        hand = ctx.scene.gripper
        assert isinstance(hand, AlohaHand)
        if hand.holding is not None and hand.holding not in grasps:
            grasps[hand.holding] = (hand.active, ctx.scene.body_pos(hand.holding).copy())
        idle = "left" if hand.active == "right" else "right"
        ees.append((ctx.data.xpos[hand.arms[idle].ee].copy(), hand.position.copy()))

    ep = rollout(scene, seed, step_callbacks=[record])
    return ep, grasps, ees


def test_conveyor_arms_pick_where_predicted_and_sort_into_the_bins(
    conveyor: ConveyorSorting,
) -> None:
    """Seed 0 (can first): the left arm takes the can near the belt's upstream end, the right
    arm the bottle downstream; each object is grasped by the arm its plan task names, within
    2 cm of the predicted pick point, and lands in its own bin; the idle arm stays over the
    bins' side, off the belt, and clear of the working arm."""
    conveyor.reset(scene_rng(0))
    plan = conveyor.make_plan()
    hand = conveyor.gripper
    assert isinstance(hand, AlohaHand)
    homes = {s: home_position(hand.bases[s]) for s in ("left", "right")}
    picks = predict_picks(plan, conveyor, hand.bases, homes, "right")
    ep, grasps, ees = _rollout_with_grasps(conveyor, 0)
    assert ep.meta["success"], ep.meta["success_breakdown"]
    tasks = ep.meta["plan"]["tasks"]
    assert [t["obj"] for t in tasks] == ["can", "plastic"]
    assert [t["arm"] for t in tasks] == ["left_gripper", "right_gripper"]  # both arms work
    for task, (side, where) in zip(tasks, picks, strict=True):
        held_by, at = grasps[task["obj"]]
        assert task["arm"] == f"{held_by}_gripper" == f"{side}_gripper"
        assert np.linalg.norm(at[:2] - where[:2]) < 0.02, (task["obj"], at, where)
    assert grasps["can"][1][0] < 0.0 < grasps["plastic"][1][0]  # upstream, then downstream
    assert {o: conveyor.in_bin(o) for o in ("plastic", "can")} == {
        "plastic": "plastic_bin",
        "can": "metal_bin",
    }
    idle = np.array([e[0] for e in ees])
    gap = np.array([np.linalg.norm(a - b) for a, b in ees])
    assert idle[:, 1].min() > BELT_HALF[1] + 0.02  # never over the belt
    assert idle[:, 2].min() > 0.25 and gap.min() > 0.1


def test_conveyor_prediction_follows_the_belt(conveyor: ConveyorSorting) -> None:
    """predict_picks: on a still belt an item is picked where it lies; on the moving belt
    downstream of its start by no more than the belt speed times the episode's time, never
    past the end stop (the item's front at the pick region's end); the arm is the one with
    the least stretch to both its pick point and its target."""
    conveyor.reset(scene_rng(9))
    plan = conveyor.make_plan()
    hand = conveyor.gripper
    assert isinstance(hand, AlohaHand)
    homes = {s: home_position(hand.bases[s]) for s in ("left", "right")}
    start = {o: np.array(conveyor.body_pos(o)) for o in plan.objects}
    moving = predict_picks(plan, conveyor, hand.bases, homes, "right")
    v = belt_velocity(conveyor)
    assert v[0] == pytest.approx(conveyor.params["belt_speed"]) and v[1] == v[2] == 0.0
    for task, (side, p) in zip(plan.tasks, moving, strict=True):
        assert task.pick_region is not None
        assert start[task.obj][0] < p[0] <= task.pick_region[1]
        assert p[0] - start[task.obj][0] <= v[0] * conveyor.max_duration_s
        assert p[1] == start[task.obj][1]
        assert task.arm == f"{side}_gripper"
    # seed 9: the bottle goes second and rides to the end stop, where its front (capsule
    # half-length 0.045 + radius 0.024 ahead of its centre, lying along the belt) stops
    last_task, (_, last) = plan.tasks[-1], moving[-1]
    assert last_task.obj == "plastic" and last_task.pick_region is not None
    assert last[0] == pytest.approx(last_task.pick_region[1] - 0.069, abs=3e-3)
    saved = conveyor.model.geom_surfacevel.copy()
    try:
        conveyor.model.geom_surfacevel[:] = 0.0
        still = predict_picks(plan, conveyor, hand.bases, homes, "right")
    finally:
        conveyor.model.geom_surfacevel[:] = saved
    for task, (_, p) in zip(plan.tasks, still, strict=True):
        np.testing.assert_array_equal(p, start[task.obj])


def test_conveyor_home_yaw_and_first_arm_takes_over(conveyor: ConveyorSorting) -> None:
    """Each conveyor arm's home gripper yaw is its natural wrist angle (base yaw + pi/2; table
    setting: exactly 0, unchanged); after make_plan the other arm is active, so the first
    task's arm takes over and the controller starts from that arm's own yaw."""
    for side in ("left", "right"):
        assert home_yaw(BASES["table_setting"][side]) == 0.0
        base = BASES["conveyor_sorting"][side]
        assert home_yaw(base) == pytest.approx(base[3] + math.pi / 2)
    for seed in (0, 4):
        conveyor.reset(scene_rng(seed))
        plan = conveyor.make_plan()
        hand = conveyor.gripper
        assert isinstance(hand, AlohaHand)
        first = plan.tasks[0].arm
        assert first is not None and f"{hand.active}_gripper" != first
        arm = hand.arms[first.removesuffix("_gripper")]
        assert yaw_of(conveyor.data.xquat[arm.ee]) == pytest.approx(arm.ik.home_yaw, abs=1e-3)


@pytest.mark.slow
def test_conveyor_wrong_bin_is_exact_on_aloha() -> None:
    """wrong_bin on ALOHA conveyor sorting passes make_episode's checks (identical to the
    nominal twin before the onset, labels from it on, the task check failing) and the object
    really lands in the other bin."""
    ep = fi.make_episode("conveyor_sorting", 0, failure="wrong_bin", embodiment="aloha")
    assert ep.failure == "wrong_bin" and ep.onset_step is not None
    assert ep.labels[: ep.onset_step].sum() == 0 and ep.labels[ep.onset_step :].all()
    assert not ep.meta["success"]
    wrong = [o for o, ok in ep.meta["success_breakdown"].items() if not ok]
    assert len(wrong) == 1
    task = next(t for t in ep.meta["plan"]["tasks"] if t["obj"] == wrong[0])
    assert task["label"] != {"plastic": "bin:plastic_bin", "can": "bin:metal_bin"}[wrong[0]]


@pytest.mark.slow
def test_conveyor_object_size_benign_passes_on_aloha() -> None:
    """object_size (the benign variation that changes physics: bigger or smaller items must
    still be grasped by the arms' fingers and fit the bins) passes the task check on ALOHA."""
    ep = fi.make_episode("conveyor_sorting", 1, benign=["object_size"], embodiment="aloha")
    assert ep.meta["success"] and ep.labels.sum() == 0
    assert ep.benign == ("object_size",) and ep.meta["embodiment"] == "aloha"
