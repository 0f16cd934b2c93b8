"""``aloha``: the bimanual ViperX 300s of ALOHA (the paper's table-setting robot, Table 7).

Two 6-DOF ViperX 300s arms from ``gym-aloha``'s MJCF fragments (``vx300s_left.xml``,
``vx300s_right.xml``, ``vx300s_dependencies.xml`` and their STL meshes) are attached into the scene's
:class:`mujoco.MjSpec` with the prefix ``aloha/``. Each arm gets:

* a massless body ``aloha/<side>_gripper`` on its gripper link, the end effector's tracked point:
  its origin is :attr:`AlohaHand.reach` above the fingertips along the gripper's axis, its x axis is
  the fingers' closing direction and its z axis points back up the gripper, so with the gripper
  pointing down it has the mocap gripper's frame (yaw = closing direction) and the scripted
  controller's heights carry over unchanged;
* joint-position actuators on its six joints and one on the left finger, the right finger coupled to
  it by a joint equality (one gripper command per arm, as on the real robot);
* a wrist camera ``<side>_wrist`` (gym-aloha's, looking past the fingers);
* one inactive weld ``<side>_gripper_grasp_<obj>`` per object (weld-at-closure, as the mocap gripper).

Departures from gym-aloha, each for tracking with joint targets from IK at the scene's 240 Hz:
the arm links are gravity-compensated (``gravcomp``; it stands in for the servos' integral term),
the joints get armature (the Dynamixels' geared rotor inertia) and far less ``frictionloss`` than
gym-aloha's 30-60 N m (which would hold a wrist servo of ``kp`` 50 still), and the position
actuators are stiffer with velocity damping. The finger slides open up to 9 cm per finger
(gym-aloha: 5.7 cm; a 14.1 cm pad gap against 6.9 cm) so that the 12 cm plate fits between the pads: the one dimension in which this
gripper is not the real ViperX's (docs/embodiments.md).

Arms are placed per task (:data:`BASES`): for ``table_setting`` both stand at the table's far edge
like the real ALOHA, facing the table (the camera side); each task's object is picked by the arm
that reaches both its start and its target best (:meth:`Aloha.assign_arms`), and
:meth:`AlohaHand.use` switches which arm the commands drive. Both arms start at home (gripper
down, raised over a point 5 cm in front of the base; solved by IK from gym-aloha's start
keyframe), and the idle arm returns there at a bounded joint speed. (Parking the idle arm with its
waist turned outwards was tried: the arm taking over then swings its waist back while reaching
out and sweeps low over the objects near its base.) The plan ends between the two homes, not at
the scene's home in front of the table (an arm reaching there sweeps over the placed objects).
The table-setting moves span up to 0.67 m (start slots on the right, the fork's place on the far
left) against a ViperX's ~0.5 m top-down reach, so the bases stand 0.4 m apart near the
middle of the far edge, where one arm reaches both ends of every move.

``conveyor_sorting`` (the scene unchanged: belt, bins, timing and task check): the arms stand
on the floor on the belt's far side, flanking the two bins, the left one beyond the plastic
bin at (-0.30, 0.30), the right one beyond the metal bin at (0.35, 0.30), each turned towards
the belt. The first item is picked near the pick region's upstream end (x -0.12 to 0.10 over seeds
0-99), the second downstream up to the end stop (x 0 to 0.36) while the first is sorted, and
swap/wrong-bin failures send either item to either bin; from a grid search over base
positions, this layout has the smallest worst stretch over those moves (0.47 m from the base
against the ~0.56 m the IK reaches at pick height, checked on a grid). On a belt the pick
point is not the start: :func:`predict_picks` walks the plan through the controller's
timing (approach from the arm's own home, wait for the item to enter the pick region,
descend, close; the belt carries the items on meanwhile, up to the end stop) and each task
gets the arm with the least stretch to its predicted pick point and its bin (1-2 cm from
the real grasps). Seeds 0-99: the left arm takes the first item upstream and the right arm
the second downstream in 80, the right arm does both in 18 (the first item already far
along), the left arm both in 2 (the second close behind the first).
Each arm's home yaw is its natural wrist angle (:func:`home_yaw`, table setting: 0), and the
first task's arm takes over from the other one at the start (:meth:`Aloha.assign_arms`), so
the controller's grasp yaws stay near the working arm's natural angle: a half-turn of the
wrist (:func:`_flip`) over the belt swung the hand off its path and knocked the bottle off
the belt. The idle arm waits raised over its own base, beside the bins (>= 0.14 m from the
belt's far edge, 0.3 m up), and never touches the other arm (checked per step on seeds).

Each control step, :meth:`AlohaHand.command` solves the active arm's IK with the shared mink
wrapper (:mod:`sim_tasks.embodiments.ik`: a FrameTask on the end-effector site for position and
full orientation: gripper pointing down, closing axis at the commanded yaw; a PostureTask towards
the home configuration; configuration and velocity limits; one daqp iteration) on a kinematic
copy of that arm alone, and writes the resulting joint targets to the actuators. The scene's
meshes are decimated (:func:`~sim_tasks.embodiments.assets.decimate_spec_meshes`, 30 k to 11 k
triangles) for rendering speed; collisions use their convex hulls either way. A
two-finger grasp is the same at yaw and yaw + pi: the hand turns the gripper to whichever keeps
the wrist nearer its natural angle over the target (:func:`_flip`; never while holding), since
the wrist turns only +-pi and a far yaw would tilt the gripper or cost reach.

Actions (14,) and proprio (14,) follow ALOHA's layout: per arm (left, then right) waist, shoulder,
elbow, forearm_roll, wrist_angle, wrist_rotate (rad) and the gripper's finger slide (m); actions
are the joint targets, proprio the joint positions.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from .._gl import mujoco
from ..errors import SimError
from . import assets, ik
from .base import Embodiment, Hand, contact_sides, weld_at_current_pose, yaw_of
from .ik import kinematic_model, yaw_down_rotation

SIDES = ("left", "right")
JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
PREFIX = "aloha/"

#: Base pose (x, y, z, yaw about world z, radians) of each arm per task. The arm's own +x (its
#: reach direction at waist 0) points along the yaw. Table setting: both arms on the table's far
#: edge (y = +0.36 is the table's far side), turned towards the workspace they share.
#: Conveyor sorting: the arms flank the two bins on the belt's far side, one beyond each bin,
#: turned towards the belt's middle (module docstring).
BASES: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "table_setting": {
        "left": (-0.2, 0.30, 0.0, -math.pi / 2),
        "right": (0.2, 0.30, 0.0, -math.pi / 2),
    },
    "conveyor_sorting": {
        "left": (-0.30, 0.30, 0.0, math.atan2(-0.2, 0.3)),
        "right": (0.35, 0.30, 0.0, math.atan2(-0.2, -0.2)),
    },
}
#: gym-aloha's start keyframe: the seed of the home configuration's IK.
KEYFRAME_Q = np.array([0.0, -0.96, 1.16, 0.0, -0.3, 0.0])
#: Home of the end effector in the arm's base frame (forward, left, up), metres: raised over the
#: arm's own corner, gripper pointing down, fingers closing along the world x axis (yaw 0).
HOME_EE = (0.05, 0.0, 0.30)
REACH = 0.082  # end-effector point to fingertip bottom, metres (the mocap gripper's palm distance)
FINGER_MIN, FINGER_MAX = 0.021, 0.09  # left-finger slide range, metres
# Total pad gap = 2 * finger - FINGER_OFFSET (measured on gym-aloha's finger meshes: 2.8 mm at
# 0.021, 69.2 mm at 0.057).
FINGER_OFFSET = 0.0392
FINGERTIP = 0.1537  # fingertip bottom along the gripper link's x, metres from the link origin

# Servo gains per joint: natural frequency _WN (rad/s) at damping ratio _ZETA on the joint's
# inertia at home (armature included, measured: _INERTIA kg m^2). Stiff enough that the end
# effector trails a 0.3 m/s IK target by only a few mm (lag ~ 2 zeta / wn); stable at 240 Hz
# (wn dt = 0.6).
_INERTIA = np.array([0.15, 0.21, 0.15, 0.022, 0.026, 0.011])
_WN, _ZETA = 150.0, 0.8
_KP = _INERTIA * _WN**2
_KV = 2.0 * _ZETA * _INERTIA * _WN
_ARMATURE = np.array([0.1, 0.1, 0.05, 0.02, 0.02, 0.01])
_FRICTION = 0.2
_FINGER_KP, _FINGER_KV, _FINGER_FORCE = 600.0, 8.0, 25.0
_IDLE_SPEED = 2.0  # rad/s, the idle arm's return to home
_IK_SPEED = 3.0  # rad/s, joint velocity limit of the IK
_IK_ITERS = 1  # IK iterations per control step (the target moves smoothly)
MESH_REDUCTION = 0.8  # 30 k -> 11 k triangles (the small meshes are kept)
#: Control step the IK's velocity limits refer to, seconds (both scenes: 4 steps of 1/240 s).
CONTROL_DT = 4.0 / 240.0


def asset_dir() -> Path:
    """gym-aloha's MJCF/mesh folder; a one-line SimError naming the package when missing."""
    return assets.asset_file("aloha", "assets", "vx300s_left.xml").parent


# ---------------------------------------------------------------------------------- model building
def _ee_quat() -> np.ndarray:
    """(4,) wxyz of the end-effector frame in the gripper link's frame.

    Columns of the rotation are the end-effector axes in link coordinates: x = link y (the
    fingers' closing axis), y = -link z, z = -link x (back up the gripper).
    """
    mat = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.ravel())
    return quat


def arms_spec(
    bases: dict[str, tuple[float, float, float, float]], *, with_fingers: bool = True
) -> Any:
    """One MjSpec holding gym-aloha's arms at ``bases``, with our end-effector bodies.

    Both arms share one spec (and so one copy of the meshes) and enter the scene by one
    ``attach``.

    Args:
        bases: Per side (``"left"``/``"right"``), the base's (x, y, z, yaw) in the world.
        with_fingers: False drops the finger joints (the IK's kinematic copy).
    """
    root = asset_dir()
    arms = "".join(f'<include file="{root / f"vx300s_{side}.xml"}"/>' for side in bases)
    xml = f"""<mujoco model="aloha">
  <compiler angle="radian" meshdir="{root}"/>
  <include file="{root / "vx300s_dependencies.xml"}"/>
  <worldbody>{arms}</worldbody>
</mujoco>"""
    try:
        spec = mujoco.MjSpec.from_string(xml)
    except Exception as exc:
        raise SimError(f"embodiment 'aloha': gym-aloha's arm MJCF does not load: {exc}") from None
    for j in spec.joints:
        j.frictionloss = _FRICTION
    for b in spec.bodies:
        b.gravcomp = 1.0
    for side, (x, y, z, yaw) in bases.items():
        _edit_arm(spec, side, (x, y, z), yaw, with_fingers)
    if with_fingers:  # the scene's copy: decimated meshes render faster (assets.py's cache)
        assets.decimate_spec_meshes(spec, root, MESH_REDUCTION)
    return spec


def _edit_arm(spec: Any, side: str, pos: Sequence[float], yaw: float, with_fingers: bool) -> None:
    base = spec.body(f"vx300s_{side}")
    base.pos = list(pos)
    base.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT  # drop the fragment's euler
    base.quat = _base_quat(yaw)
    link = spec.body(f"vx300s_{side}/gripper_link")
    ee = link.add_body(
        name=f"{side}_gripper", pos=[FINGERTIP - REACH, 0.0, 0.0], quat=_ee_quat().tolist()
    )
    ee.add_site(name=f"{side}_grasp")  # the IK's frame (the same pose as the body)
    for i, name in enumerate(JOINTS):
        spec.joint(f"vx300s_{side}/{name}").armature = float(_ARMATURE[i])
    left = spec.joint(f"vx300s_{side}/left_finger")
    right = spec.joint(f"vx300s_{side}/right_finger")
    left.range = [FINGER_MIN, FINGER_MAX]
    right.range = [-FINGER_MAX, -FINGER_MIN]
    if not with_fingers:
        spec.delete(left)
        spec.delete(right)
        return
    # the two finger hulls touch when closed; they are one gripper, not a collision
    spec.add_exclude(
        bodyname1=f"vx300s_{side}/left_finger_link", bodyname2=f"vx300s_{side}/right_finger_link"
    )
    for j in (left, right):
        j.damping = [2.0, 0.0, 0.0]
        j.armature = 0.01


def home_position(base: Sequence[float]) -> np.ndarray:
    """(3,) world position of an arm's home end-effector point (:data:`HOME_EE` in its frame)."""
    x, y, z, yaw = base
    c, s = math.cos(yaw), math.sin(yaw)
    fx, fy, fz = HOME_EE
    return np.array([x + c * fx - s * fy, y + s * fx + c * fy, z + fz])


def home_yaw(base: Sequence[float]) -> float:
    """Yaw of an arm's gripper at home: the wrist's natural angle (wrist_rotate 0) over its
    base, the base's yaw + pi/2 (table setting: exactly 0, the mocap gripper's home yaw).

    Rounded to 1e-9 rad: a base pose read back from a compiled model (:func:`base_pose`) has
    its yaw to within float error only."""
    return round(float(base[3]) + math.pi / 2, 9) + 0.0  # + 0.0: no -0.0


def _base_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _joint(side: str, name: str) -> str:
    return f"{PREFIX}vx300s_{side}/{name}"


def add_aloha(spec: Any, task: str, objects: Sequence[str]) -> None:
    """Attach both arms, their actuators, finger couplings, grasp welds and wrist cameras."""
    bases = BASES.get(task)
    if bases is None:
        raise SimError(
            f"embodiment 'aloha' has no set-up for task {task!r} (it supports: {', '.join(BASES)})"
        )
    spec.attach(arms_spec(bases), prefix=PREFIX, frame=spec.worldbody.add_frame())
    for side in SIDES:
        cam = spec.camera(f"{PREFIX}{side}_wrist")
        if cam is not None:
            cam.name = f"{side}_wrist"
        _add_actuators(spec, side)
        for obj in objects:
            spec.add_equality(
                name=f"{side}_gripper_grasp_{obj}",
                type=mujoco.mjtEq.mjEQ_WELD,
                objtype=mujoco.mjtObj.mjOBJ_BODY,
                name1=f"{PREFIX}{side}_gripper",
                name2=obj,
                active=False,
                solref=[0.01, 1.0],
            )


def _add_actuators(spec: Any, side: str) -> None:
    """Six joint-position servos and the gripper's, the right finger mirroring the left."""
    for i, name in enumerate(JOINTS):
        act = spec.add_actuator(name=f"{side}_{name}", target=_joint(side, name))
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=float(_KP[i]), kv=float(_KV[i]))
    act = spec.add_actuator(name=f"{side}_gripper", target=_joint(side, "left_finger"))
    act.trntype = mujoco.mjtTrn.mjTRN_JOINT
    act.set_to_position(kp=_FINGER_KP, kv=_FINGER_KV)
    act.ctrlrange = [FINGER_MIN, FINGER_MAX]
    act.ctrllimited = 1
    act.forcerange = [-_FINGER_FORCE, _FINGER_FORCE]
    act.forcelimited = 1
    spec.add_equality(
        name=f"{side}_finger_coupling",
        type=mujoco.mjtEq.mjEQ_JOINT,
        name1=_joint(side, "right_finger"),
        name2=_joint(side, "left_finger"),
        data=[0.0, -1.0] + [0.0] * 10,  # right = -left
    )


# ---------------------------------------------------------------------------------- IK
class ArmIK(ik.ArmIK):
    """The shared mink IK (:class:`sim_tasks.embodiments.ik.ArmIK`) of one ViperX arm.

    Runs on a geometry-free kinematic copy of the arm alone (six joints, the base where the
    scene has it), on the end-effector site ``<side>_grasp``: position and full orientation
    (gripper down, closing axis at a yaw; orientation cost 0.3), a weak posture task towards
    home, joint and velocity limits; one daqp iteration per control step (the target moves
    smoothly).

    Args:
        side: ``"left"`` or ``"right"``.
        base: (x, y, z, yaw) of the arm's base in the world.
        dt: Control step, seconds (the velocity limits hold per step).
    """

    def __init__(self, side: str, base: Sequence[float], dt: float) -> None:
        x, y, z, yaw = base
        model = kinematic_model(arms_spec({side: (x, y, z, yaw)}, with_fingers=False))
        super().__init__(
            model,
            f"{side}_grasp",
            KEYFRAME_Q,
            dt=dt,
            orientation_cost=0.3,
            posture_cost=1e-3,
            max_velocity=_IK_SPEED,
            iterations=_IK_ITERS,
            damping=1e-4,
        )
        self.home_pos = home_position(base)
        self.home_yaw = home_yaw(base)
        self.home = self.converge(
            KEYFRAME_Q, self.home_pos, yaw_down_rotation(self.home_yaw), tol=1e-5
        )
        self.posture = self.home.copy()
        self.posture_task.set_target(self.home)

    def solve_yaw(
        self, q: np.ndarray, pos: ArrayLike, yaw: float, iterations: int | None = None
    ) -> np.ndarray:
        """(6,) joint targets moving ``q`` towards ``pos`` (3,) with the gripper down at ``yaw``."""
        return self.solve(q, pos, yaw_down_rotation(yaw), iterations)

    def ee_pose(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        """(3,) position and yaw of the end effector at joint angles ``q`` (forward kinematics)."""
        pos, rot = self.site_pose(q)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rot.ravel())
        return pos, yaw_of(quat)


# ---------------------------------------------------------------------------------- runtime
@dataclasses.dataclass
class _Arm:
    """Ids of one arm in the compiled scene, and its commanded joint targets."""

    side: str
    qpos: np.ndarray  # (6,) qpos addresses of the joints
    dof: np.ndarray  # (6,) dof addresses
    ctrl: np.ndarray  # (6,) actuator ids
    finger_ctrl: int
    finger_qpos: int
    finger_qpos_r: int
    finger_geoms: tuple[frozenset[int], frozenset[int]]
    ee: int  # end-effector body
    root: int  # gripper link: its subtree renders as the entity
    welds: dict[str, int]
    ik: ArmIK
    q_cmd: np.ndarray  # (6,) current joint targets
    finger_cmd: float = FINGER_MIN
    flip: bool = False  # the IK target's yaw is the commanded one + pi (see AlohaHand.command)


def _bind_arm(
    model: Any, side: str, objects: Sequence[str], base: Sequence[float], dt: float
) -> _Arm:
    jnt = [model.joint(_joint(side, j)) for j in JOINTS]
    link = model.body(f"{PREFIX}vx300s_{side}/gripper_link").id

    def finger_geoms(finger: str) -> frozenset[int]:
        body = model.body(f"{PREFIX}vx300s_{side}/{finger}_finger_link").id
        return frozenset(int(g) for g in np.flatnonzero(model.geom_bodyid == body))

    return _Arm(
        side=side,
        qpos=np.array([int(j.qposadr[0]) for j in jnt]),
        dof=np.array([int(j.dofadr[0]) for j in jnt]),
        ctrl=np.array([model.actuator(f"{side}_{j}").id for j in JOINTS]),
        finger_ctrl=model.actuator(f"{side}_gripper").id,
        finger_qpos=int(model.joint(_joint(side, "left_finger")).qposadr[0]),
        finger_qpos_r=int(model.joint(_joint(side, "right_finger")).qposadr[0]),
        finger_geoms=(finger_geoms("left"), finger_geoms("right")),
        ee=model.body(f"{PREFIX}{side}_gripper").id,
        root=link,
        welds={o: model.equality(f"{side}_gripper_grasp_{o}").id for o in objects},
        ik=ArmIK(side, base, dt),
        q_cmd=np.zeros(6),
    )


def _flip(base: Sequence[float], pos: ArrayLike, yaw: float, flip: bool) -> bool:
    """Whether the arm should turn its gripper to ``yaw + pi`` (the same grasp: two fingers).

    The gripper's natural yaw over ``pos`` (wrist_rotate 0) is the direction from the base to
    ``pos`` plus pi/2; the wrist only turns by +-pi, so a target yaw far from it tilts the
    gripper or costs reach. The choice keeps the wrist within pi/2 of natural, with a 20 degree
    hysteresis so that it does not chatter; the hand only changes it while holding nothing, and
    only 0.2 m or more from the base (nearer, the base's direction says little).
    """
    p = np.asarray(pos, dtype=float)
    if math.hypot(p[0] - base[0], p[1] - base[1]) < 0.2:
        return flip
    natural = math.atan2(p[1] - base[1], p[0] - base[0]) + math.pi / 2
    err = math.remainder(yaw + math.pi * flip - natural, 2 * math.pi)
    return (not flip) if abs(err) > math.pi / 2 + math.radians(20) else flip


def base_pose(model: Any, side: str) -> tuple[float, float, float, float]:
    """(x, y, z, yaw) of an arm's base in a compiled scene (its body hangs from the world)."""
    b = model.body(f"{PREFIX}vx300s_{side}").id
    x, y, z = (float(v) for v in model.body_pos[b])
    return x, y, z, yaw_of(np.asarray(model.body_quat[b]))


def opening_to_finger(opening: float) -> float:
    """Left-finger slide target (m) for a total pad gap ``opening`` (m), within the range."""
    return min(max(0.5 * (opening + FINGER_OFFSET), FINGER_MIN), FINGER_MAX)


class AlohaHand(Hand):
    """Both arms of an ALOHA scene; commands drive the arm chosen by :meth:`use`.

    Args:
        model, data: The compiled scene and its data.
        objects: The graspable object bodies.
    """

    reach = REACH
    #: The scripted controller leads a tracked object by its velocity times this (s). Zero: the
    #: arms' own servo lag is far below the mocap gripper's 0.04 s, and leading a held object
    #: (which moves with the hand) by more than the hand's lag drives the hand after it.
    track_lag = 0.0

    def __init__(self, model: Any, data: Any, objects: Sequence[str]) -> None:
        self.model, self.data = model, data
        self.objects = tuple(objects)
        self.obj_body = {o: model.body(o).id for o in objects}
        self.bases = {s: base_pose(model, s) for s in SIDES}
        self.dt = CONTROL_DT
        self.arms = {s: _bind_arm(model, s, objects, self.bases[s], self.dt) for s in SIDES}
        self.active = "right"
        self.holding: str | None = None
        self._holder: str | None = None
        self.cmd_yaw = 0.0

    def set_control_dt(self, dt: float) -> None:
        """The scene's control step, seconds: the IK's velocity limits and the idle arm's
        return speed hold per step of this length."""
        self.dt = self.control_dt = float(dt)
        for arm in self.arms.values():
            arm.ik.dt = self.dt

    # ----------------------------------------------------------------- commands
    def use(self, arm: str | None) -> None:
        """Drive ``arm`` (``"left_gripper"``/``"right_gripper"``) from now on; None keeps the
        current one."""
        if arm is None:
            return
        side = arm.removesuffix("_gripper")
        if side not in self.arms:
            raise SimError(f"aloha: arm must be one of {list(Aloha.end_effectors)}, got {arm!r}")
        self.active = side

    def command(self, pos: ArrayLike, yaw: float, opening: float) -> None:
        """IK for the active arm towards (``pos``, ``yaw``), its gripper to ``opening``; the
        idle arm steps back towards home."""
        d = self.data
        step = _IDLE_SPEED * self.dt
        for side, arm in self.arms.items():
            if side == self.active:
                if self.holding is None:
                    arm.flip = _flip(self.bases[side], pos, yaw, arm.flip)
                arm.q_cmd = arm.ik.solve_yaw(arm.q_cmd, pos, yaw + math.pi * arm.flip)
                arm.finger_cmd = opening_to_finger(opening)
            else:
                arm.q_cmd = arm.q_cmd + np.clip(arm.ik.home - arm.q_cmd, -step, step)
                arm.finger_cmd = FINGER_MIN
            d.ctrl[arm.ctrl] = arm.q_cmd
            d.ctrl[arm.finger_ctrl] = arm.finger_cmd
        self.cmd_yaw = float(yaw)

    def touching(self, obj: str) -> tuple[bool, bool]:
        """Whether the active arm's (left, right) finger touches ``obj``."""
        arm = self.arms[self.active]
        left, right = contact_sides(self.model, self.data, self.obj_body[obj], arm.finger_geoms)
        return left, right

    def attach(self, obj: str) -> None:
        arm = self.arms[self.active]
        weld_at_current_pose(self.model, self.data, arm.welds[obj], arm.ee, self.obj_body[obj])
        self.holding, self._holder = obj, self.active

    def release(self) -> str | None:
        obj, holder = self.holding, self._holder
        if obj is not None and holder is not None:
            self.data.eq_active[self.arms[holder].welds[obj]] = 0
        self.holding = self._holder = None
        return obj

    def reset(self) -> None:
        for arm in self.arms.values():
            for eq in arm.welds.values():
                self.data.eq_active[eq] = 0
        self.holding = self._holder = None
        self.active = "right"

    def set_home(self, pos: Sequence[float] | None = None) -> None:
        """Both arms at rest in the home configuration, grippers closed; ``pos`` is ignored (the
        arms' home is a joint configuration)."""
        d = self.data
        for arm in self.arms.values():
            home = arm.ik.home
            arm.q_cmd = home.copy()
            arm.finger_cmd = FINGER_MIN
            arm.flip = False
            d.qpos[arm.qpos] = home
            d.qvel[arm.dof] = 0.0
            d.qpos[arm.finger_qpos] = FINGER_MIN
            d.qpos[arm.finger_qpos_r] = -FINGER_MIN
            d.ctrl[arm.ctrl] = home
            d.ctrl[arm.finger_ctrl] = FINGER_MIN

    # ----------------------------------------------------------------- state
    @property
    def position(self) -> np.ndarray:
        """(3,) the active end effector's point, world frame."""
        return self.data.xpos[self.arms[self.active].ee]

    @property
    def yaw(self) -> float:
        return yaw_of(self.data.xquat[self.arms[self.active].ee])

    @property
    def opening(self) -> float:
        """Total gap between the active gripper's finger pads, metres."""
        q = float(self.data.qpos[self.arms[self.active].finger_qpos])
        return 2.0 * q - FINGER_OFFSET

    @property
    def iks(self) -> tuple[ArmIK, ...]:
        """Both arms' IK (left, right), e.g. to time ``solve`` in a benchmark."""
        return tuple(self.arms[s].ik for s in SIDES)

    @property
    def entity_bodies(self) -> tuple[int, ...]:
        return tuple(self.arms[s].ee for s in SIDES)

    @property
    def entity_root_bodies(self) -> tuple[int, ...]:
        return tuple(self.arms[s].root for s in SIDES)

    def action(self) -> np.ndarray:
        """(14,) joint targets: per arm (left, right) six joints (rad) and the finger slide (m)."""
        return np.concatenate(
            [np.append(self.arms[s].q_cmd, self.arms[s].finger_cmd) for s in SIDES]
        )

    def proprio(self) -> np.ndarray:
        """(14,) joint positions in the layout of :meth:`action`."""
        q = self.data.qpos
        return np.concatenate(
            [np.append(q[self.arms[s].qpos], q[self.arms[s].finger_qpos]) for s in SIDES]
        )


# ---------------------------------------------------------------------------------- embodiment
def _names(kind: str) -> tuple[str, ...]:
    return tuple(f"{s}_{j}{kind}" for s in SIDES for j in (*JOINTS, "gripper"))


class Aloha(Embodiment):
    """The bimanual ViperX 300s (see module docstring)."""

    name: ClassVar[str] = "aloha"
    end_effectors: ClassVar[tuple[str, ...]] = ("left_gripper", "right_gripper")
    action_names: ClassVar[tuple[str, ...]] = _names("_target")
    proprio_names: ClassVar[tuple[str, ...]] = _names("_pos")
    tasks: ClassVar[tuple[str, ...]] = tuple(BASES)

    def check_available(self) -> None:
        asset_dir()

    def add_to(self, spec: Any, task: str, objects: Sequence[str]) -> None:
        self.check_task(task)
        add_aloha(spec, task, objects)

    def bind(self, model: Any, data: Any, objects: Sequence[str]) -> AlohaHand:
        return AlohaHand(model, data, objects)

    def home(self, task: str, default: Sequence[float]) -> tuple[float, float, float]:
        """Between the two arms' homes (raised over the far edge; conveyor: over the gap
        between the bins): where the plan ends."""
        self.check_task(task)
        mid = 0.5 * (home_position(BASES[task]["left"]) + home_position(BASES[task]["right"]))
        x, y, z = (float(v) for v in mid)
        return (x, y, z)

    def assign_arms(self, plan: Any, scene: Any) -> Any:
        """Give each task without an arm the arm that reaches its pick point and target best,
        and end the plan between the two arms' own homes.

        The pick point is where the object will be when the arm closes on it
        (:func:`predict_picks`): its start on a table, downstream of it on a moving belt. The
        plan's home is the midpoint of the arms' homes, not the scene's home (table setting: in
        front of the table, which an arm reaches only by sweeping over the placed objects).
        Either arm reaches it, so plan edits that reorder the tasks keep a valid home.
        """
        hand = scene.gripper
        homes = {s: home_position(hand.bases[s]) for s in SIDES}
        picks = predict_picks(plan, scene, hand.bases, homes, hand.active)
        for i, (task, (arm, _)) in enumerate(zip(plan.tasks, picks, strict=True)):
            if getattr(task, "arm", None) is None:
                plan.tasks[i] = dataclasses.replace(task, arm=f"{arm}_gripper")
        if plan.tasks:
            first = str(plan.tasks[0].arm).removesuffix("_gripper")
            if first in hand.arms and hand.arms[first].ik.home_yaw != 0.0:
                # The controller starts at yaw 0 with the active arm, and an arm taking over
                # starts from its own yaw. An arm whose home yaw is not 0 (conveyor sorting)
                # should start from it, so that the controller's grasp yaw (the equivalent
                # mod pi nearest its current yaw) stays near that arm's natural wrist angle and
                # no half-turn of the wrist (_flip) is needed over the belt: the other arm is
                # made active, and the first task's arm takes over at its start.
                hand.active = "left" if first == "right" else "right"
        plan.home = self.home(scene.name, plan.home)
        return plan


# The scripted controller's nominal phase timing (speed 1; sim_tasks.controller's _FIXED,
# _MOVE_SPEED and _MOVE_MIN), mirrored to predict where an arm will meet an object on a belt.
# It cannot be imported here (the controller imports the embodiments: the import contracts
# forbid the cycle); tests/test_embodiment_aloha.py checks the prediction against the rollout's
# own grasps, so a change of the controller's timing shows there.
_PHASE_S = {"descend": 0.7, "close": 0.45, "lift": 0.6, "release": 0.35, "retreat": 0.5}
_MOVE_SPEED, _MOVE_MIN = 0.32, 0.7
_CLOSE_AT = 0.15  # fraction of the close phase by which the fingers meet an item (the weld)


def _move_s(a: np.ndarray, b: np.ndarray, speed: float) -> float:
    return max(_MOVE_MIN, float(np.linalg.norm(b - a)) / _MOVE_SPEED) / speed


def belt_velocity(scene: Any) -> np.ndarray:
    """(3,) world velocity of the scene's moving support surface (zero without one).

    The conveyor's belt is a static geom with a ``surfacevel`` (:mod:`sim_tasks.conveyor_sorting`);
    an item riding it moves at that velocity. Of several moving surfaces the fastest is taken.
    """
    vel = np.asarray(scene.model.geom_surfacevel, dtype=float).reshape(-1, 6)[:, :3]
    if len(vel) == 0:
        return np.zeros(3)
    return vel[int(np.argmax(np.linalg.norm(vel, axis=1)))].copy()


def predict_picks(
    plan: Any,
    scene: Any,
    bases: dict[str, tuple[float, float, float, float]],
    homes: dict[str, np.ndarray],
    active: str,
) -> list[tuple[str, np.ndarray]]:
    """Per plan task, the arm that reaches it best and (3,) where it will pick the object.

    Walks the plan through the scripted controller's nominal timing (:data:`_PHASE_S`): the
    active arm starts at its home; each task's approach goes from where that arm is (its home
    when it takes over, the release point's hover when it goes on), waits for a belt item to
    enter the task's pick region, descends and closes; then lift, carry, release and retreat
    take their time while the belt carries the other items on. An item on a belt
    (:func:`belt_velocity`; only for tasks with a ``pick_region``) moves with it, and stops at
    the region's downstream end (the end stop); an item without a pick region is picked where
    it lies. For a task without an arm each side is tried with its own predicted pick point,
    and :func:`best_arm` (the least stretch to reach both the pick point and the target)
    decides; a task that names an arm keeps it.

    Args:
        plan: The :class:`~sim_tasks.plan.Plan` (not edited).
        scene: The reset scene (object positions, plan speed, belt).
        bases: Per side, the base pose (x, y, z, yaw).
        homes: Per side, (3,) the end effector's home position.
        active: The side the controller starts with.

    Returns:
        One (side, pick point (3,)) per task, in plan order.
    """
    speed, hover = float(plan.speed), float(plan.hover_height)
    vel = belt_velocity(scene)
    start = {o: np.array(scene.body_pos(o), dtype=float) for o in plan.objects}
    front = {o: _front_extent(scene, o) for o in plan.objects}
    t = 0.0
    where = {s: np.array(homes[s], dtype=float) for s in SIDES}  # each arm's hand, now
    out: list[tuple[str, np.ndarray]] = []

    def obj_at(task: Any, time: float) -> np.ndarray:
        p = start[task.obj].copy()
        if task.pick_region is None:
            return p
        p = p + vel * time
        # the end stop at the region's downstream end holds the item's front there
        p[0] = min(p[0], task.pick_region[1] - front[task.obj])
        return p

    def pick(task: Any, side: str) -> tuple[float, np.ndarray]:
        """(time the arm closes on the object, where) if ``side`` does ``task`` from now."""
        p = obj_at(task, t)
        goal = np.array([p[0], p[1], hover])
        if task.pick_region is not None:
            goal[0] = min(max(goal[0], task.pick_region[0]), task.pick_region[1])
        tp = t + _move_s(where[side], goal, speed)  # approach
        if task.pick_region is not None and vel[0] > 0.0:  # wait for the item to arrive
            tp = max(tp, (task.pick_region[0] - start[task.obj][0]) / vel[0])
        tp += (_PHASE_S["descend"] + _CLOSE_AT * _PHASE_S["close"]) / speed
        return tp, obj_at(task, tp)

    for task in plan.tasks:
        target = np.asarray(task.target, dtype=float)
        fixed = getattr(task, "arm", None)
        if fixed is not None:
            side = str(fixed).removesuffix("_gripper")
        elif task.pick_region is None:
            side = best_arm(bases, start[task.obj], target)
        else:
            cand = {s: pick(task, s)[1] for s in SIDES}
            dist = {s: _stretch(bases[s], cand[s], target) for s in SIDES}
            side = min(("right", "left"), key=lambda s: dist[s])
        if side not in where:
            side = active
        tp, p = pick(task, side)
        out.append((side, p))
        lift_to = np.array([p[0], p[1], hover])
        carry_to = np.array([target[0], target[1], max(hover, target[2])])
        t = tp + (1.0 - _CLOSE_AT) * _PHASE_S["close"] / speed
        t += _PHASE_S["lift"] / speed + _move_s(lift_to, carry_to, speed)
        if task.release == "place":
            t += _PHASE_S["descend"] / speed  # lower: the controller's 0.7 s, as descend
        t += (_PHASE_S["release"] + _PHASE_S["retreat"]) / speed
        where[side] = carry_to
        active = side
    return out


def _front_extent(scene: Any, obj: str) -> float:
    """How far (m) the object's geoms reach downstream (+x) of its body origin, as it lies now."""
    m, d = scene.model, scene.data
    body = m.body(obj).id
    x0 = float(d.xpos[body][0])
    reach = 0.0
    for g in np.flatnonzero(m.geom_bodyid == body):
        rot = d.geom_xmat[g].reshape(3, 3)
        centre, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
        cx = float(d.geom_xpos[g][0] + rot[0] @ centre)
        reach = max(reach, cx + float(np.abs(rot[0]) @ half) - x0)
    return reach


def _stretch(base: Sequence[float], pick: ArrayLike, target: ArrayLike) -> float:
    """Horizontal distance from ``base`` to the farther of ``pick`` and ``target``, metres."""
    b = np.asarray(base[:2], dtype=float)
    p, t = np.asarray(pick, float)[:2], np.asarray(target, float)[:2]
    return max(float(np.linalg.norm(p - b)), float(np.linalg.norm(t - b)))


def best_arm(
    bases: dict[str, tuple[float, float, float, float]], start: ArrayLike, target: ArrayLike
) -> str:
    """The side whose base is nearest, in the horizontal plane, to the farther of ``start`` and
    ``target`` (the arm that must stretch least to do the whole pick and place); ties go right."""
    return min(("right", "left"), key=lambda side: _stretch(bases[side], start, target))


EMBODIMENT = Aloha
