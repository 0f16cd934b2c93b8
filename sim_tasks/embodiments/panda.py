"""Franka Emika Panda (7-DOF arm, parallel hand) as an embodiment, from ``gymnasium-robotics``.

The robot is the Franka of ``gymnasium_robotics/envs/assets/kitchen_franka/franka_assets``
(Apache-2.0, after vikashplus/franka): its kinematic chain, meshes and joint limits are used as
shipped. What this module changes, and why:

* **Hand body.** The hand housing and the fingers hang from a new ``hand`` body under ``link7``
  (the file puts the housing geoms on ``link7`` itself), so the renderer can give the gripper
  entity's mask exactly the hand and fingers while the arm links render as occluders
  (issue 18, item 3). A massless ``palm`` body between the finger bases is the grasp point
  (:attr:`PandaHand.position`); its frame has x along the fingers' closing axis and z up when the
  hand points down, the conventions of the floating gripper (``sim_tasks.embodiments.gripper``),
  so the scripted controller's yaw means the same on both.
* **Servo gains and gravity compensation.** The kitchen file's gains (kp 870 / 120 with joint
  damping 100 / 10) sag ~30 mm under gravity and lag ~0.1 s (NOTES.md, "Robot arms"). A real
  Panda's controller compensates gravity, so the links get ``gravcomp``; the joints get the
  reflected rotor inertia (armature 0.1) and stiffer, critically damped position servos (kp
  4500 / 2000, the gains of MuJoCo Menagerie's Panda), which track a moving target within a few
  millimetres (a few centimetres of lag at the peak speed of a carry, taken back at its end).
* **Meshes** decimated by 90 % (:data:`MESH_REDUCTION`, cached by :mod:`.assets`): 134 k -> 13 k
  visible triangles, about 3x the render rate at 256^2 with no visible change at that size.
* **Finger stroke.** Each finger slides up to 75 mm (the real hand: 40 mm), so the 12 cm plate
  fits between the pads; the one dimension in which this hand is not a Franka Hand (the ALOHA
  module widens its gripper the same way).
* **One finger actuator.** The two finger slides are coupled by a joint equality and driven by
  one position actuator (the opening command, like the real hand's single motor); finger damping
  and armature are lowered so a closure takes ~0.2 s instead of ~1 s.

Commands are end-effector targets (:meth:`PandaHand.command`); each control step they become
joint targets by differential IK (:class:`PandaIK`, the shared :class:`~.ik.ArmIK`: a 6-D frame
task on the ``palm`` site with the hand pointing down and the commanded yaw about world z, a
posture task, joint-position and velocity limits, one daqp iteration), solved on a kinematic
copy of the arm whose base sits at the same pose, so the objects' free joints and the contacts
never enter the IK. The IK integrates its own joint state (not the measured one), so the targets
are smooth and depend on the commands only.

Grasps are the weld-at-closure rule of every embodiment; while an object is held the fingers
keep their grasp width and the palm target is low-pass filtered (:meth:`PandaHand.command`), and
the scenes' elliptic friction cones are replaced by pyramidal ones (:meth:`Panda.add_to`): both
keep the stiff arm stable with a welded object. The
numbers are in docs/embodiments.md ("panda").
"""

from __future__ import annotations

import functools
import math
import pathlib
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from .._gl import mujoco
from ..errors import SimError
from . import assets
from .base import Embodiment, OneArmWelds, contact_sides, weld_at_current_pose, yaw_of
from .ik import ArmIK, kinematic_model, yaw_down_rotation

PREFIX = "panda/"
_FRANKA_DIR = ("envs", "assets", "kitchen_franka", "franka_assets")
#: Fraction of mesh triangles removed (134 k -> 13 k visible): 27 -> 89 RGB fps at 256^2 on the
#: loaded 2-core machine, no visible change at that size.
MESH_REDUCTION = 0.9
#: The scenes' control step (4 physics steps of 1/240 s), seconds: the IK's velocity-limit step.
CONTROL_DT = 4.0 / 240.0
ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
#: Per-finger slide range, metres: 150 mm total opening where the Franka Hand has 80 mm, so
#: that the 12 cm plate fits between the pads (module docstring).
FINGER_STROKE = 0.075
_HOLD_FILTER_S = 0.1  # time constant of the palm-target filter while holding, seconds
#: Palm point (finger bases) to the fingertips' bottom, metres (collision capsules, when closed).
PANDA_REACH = 0.0945
# Hand frame: link7 z offset and the -45 deg turn of the file's housing and fingers.
_HAND_POS = (0.0, 0.0, 0.107)
_HAND_QUAT = (0.92388, 0.0, 0.0, -0.382683)
_FINGER_Z = 0.1654 - 0.107  # finger bodies in the hand frame
# palm frame in the hand frame: x = the fingers' slide axis (hand y), z = -hand z (up when the
# hand points down); a half turn about (1, 1, 0) / sqrt(2).
_PALM_QUAT = (0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0)
# Menagerie Panda stiffnesses per arm joint (N m/rad) and the Franka's torque limits (N m); the
# servos' damping comes from dampratio = 1.
_KP = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
_FORCE = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
_ARMATURE = 0.1
_VEL_LIMIT = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)  # rad/s, Franka's datasheet
#: Elbow-up, hand-down posture (the IK's posture target and the seed of the home solve).
HOME_POSTURE = (0.0, -0.6, 0.0, -2.2, 0.0, 0.0, 0.0)

#: Base pose per task: (x, y, z) of ``link0`` and its yaw, the robot facing the workspace from
#: the side away from the scene camera so the arm occludes objects as a real cell's arm does.
BASE_POSES: dict[str, tuple[tuple[float, float, float], float]] = {
    "table_setting": ((0.06, 0.52, 0.0), -math.pi / 2),
    "conveyor_sorting": ((0.03, 0.52, 0.0), -math.pi / 2),
}
# A pedestal under the base where the base stands above the floor (table setting: floor at -0.75).
_PEDESTAL = {"table_setting": -0.75}


# ------------------------------------------------------------------------------------ assets
def franka_dir() -> pathlib.Path:
    """The kitchen Franka asset folder of the installed ``gymnasium-robotics`` (one-line
    SimError naming the package when it is missing)."""
    return assets.asset_file("panda", *_FRANKA_DIR, "chain.xml").parent


def _strip_names(chain: ET.Element) -> None:
    for j in chain.iter("joint"):
        j.set("name", j.get("name", "").replace("robot:panda0_", ""))
    for b in chain.iter("body"):
        b.set("name", b.get("name", "").replace("panda0_", ""))


def _regroup_hand(link7: ET.Element) -> None:
    """Move the housing geoms and the fingers of ``link7`` into a ``hand`` body (module doc)."""
    hand = ET.Element(
        "body", name="hand", pos=" ".join(map(str, _HAND_POS)), quat=" ".join(map(str, _HAND_QUAT))
    )
    for child in list(link7):
        is_housing = child.tag == "geom" and child.get("mesh", "").startswith("hand")
        if is_housing or child.tag == "body":
            link7.remove(child)
            hand.append(child)
        elif child.tag == "site":
            link7.remove(child)
    for child in hand:
        child.attrib.pop("quat", None)
        child.attrib.pop("pos", None)
        if child.tag == "body":
            child.set("pos", f"0 0 {_FINGER_Z:.6g}")
    palm = ET.SubElement(
        hand,
        "body",
        name="palm",
        pos=f"0 0 {_FINGER_Z:.6g}",
        quat=" ".join(f"{v:.9g}" for v in _PALM_QUAT),
    )
    # the IK's frame (ArmIK drives a site); group 5 is never rendered
    ET.SubElement(palm, "site", name="palm", size="0.005", group="5")
    link7.append(hand)


def _tune(chain: ET.Element) -> None:
    """Gravity compensation on every moving body; finger joints lighter (module doc)."""
    for b in chain.iter("body"):
        if b.get("name") != "link0":
            b.set("gravcomp", "1")
    for j in chain.iter("joint"):
        if j.get("name", "").startswith("finger"):
            j.set("range", f"0 {FINGER_STROKE:g}")
            j.set("damping", "10")
            j.set("armature", "0.01")
        else:
            j.set("damping", "0")
            j.set("armature", f"{_ARMATURE:g}")


def _actuators(root: ET.Element, *, with_fingers: bool) -> None:
    act = ET.SubElement(root, "actuator")
    for name, kp, force in zip(ARM_JOINTS, _KP, _FORCE, strict=True):
        ET.SubElement(
            act, "position", name=name, joint=name, kp=f"{kp:g}", dampratio="1",
            forcerange=f"{-force:g} {force:g}", ctrlrange="-6.3 6.3", ctrllimited="false",
        )  # fmt: skip
    if with_fingers:
        ET.SubElement(
            act, "position", name="fingers", joint="finger_joint1", kp="300", dampratio="1",
            forcerange="-70 70", ctrlrange=f"0 {FINGER_STROKE:g}",
        )  # fmt: skip
        eq = ET.SubElement(root, "equality")
        ET.SubElement(
            eq, "joint", name="finger_coupling", joint1="finger_joint1", joint2="finger_joint2"
        )


@functools.lru_cache(maxsize=2)
def panda_xml(with_fingers: bool = True) -> str:
    """The robot alone as an MJCF string (``link0`` at the origin); cached.

    Args:
        with_fingers: False drops the fingers and their actuator (the IK's model).
    """
    folder = franka_dir()
    assets = ET.fromstring((folder / "assets.xml").read_text())
    chain = next(iter(ET.fromstring((folder / "chain.xml").read_text())))
    _strip_names(chain)
    link7 = next(b for b in chain.iter("body") if b.get("name") == "link7")
    _regroup_hand(link7)
    if not with_fingers:
        hand = next(b for b in chain.iter("body") if b.get("name") == "hand")
        for finger in [b for b in hand if b.tag == "body" and b.get("name") != "palm"]:
            hand.remove(finger)
    _tune(chain)
    root = ET.Element("mujoco", model="panda")
    ET.SubElement(
        root, "compiler", angle="radian", meshdir=str(folder / "meshes"), autolimits="true"
    )
    for child in assets:
        if child.tag in ("asset", "default"):
            root.append(child)
    for pos in root.iter("position"):  # defaults carry the file's actuator user data
        pos.attrib.pop("user", None)
    ET.SubElement(root, "worldbody").append(chain)
    _actuators(root, with_fingers=with_fingers)
    return ET.tostring(root, encoding="unicode")


def _robot_spec(with_fingers: bool = True) -> Any:
    """The robot's spec with its meshes decimated (cached, :mod:`.assets`)."""
    try:
        spec = mujoco.MjSpec.from_string(panda_xml(with_fingers))
    except Exception as exc:
        raise SimError(
            f"embodiment 'panda': robot MJCF does not load: {str(exc).splitlines()[0]}"
        ) from None
    assets.decimate_spec_meshes(spec, franka_dir() / "meshes", MESH_REDUCTION)
    return spec


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _attach(spec: Any, task: str) -> None:
    """Attach the robot to ``spec``'s world at ``task``'s base pose (prefix ``panda/``)."""
    if task not in BASE_POSES:
        raise SimError(
            f"embodiment 'panda' has no base pose for task {task!r} (known: {sorted(BASE_POSES)})"
        )
    pos, yaw = BASE_POSES[task]
    frame = spec.worldbody.add_frame(pos=list(pos), quat=_yaw_quat(yaw))
    robot = _robot_spec(with_fingers=True)
    frame.attach_body(robot.body("link0"), PREFIX, "")
    if task in _PEDESTAL:
        bottom = _PEDESTAL[task]
        half = 0.5 * (pos[2] - bottom)
        spec.worldbody.add_geom(
            name=f"{PREFIX}pedestal", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.11, 0.11, half],
            pos=[pos[0], pos[1], bottom + half], rgba=[0.22, 0.22, 0.25, 1.0],
        )  # fmt: skip


# ------------------------------------------------------------------------------------ IK
class PandaIK(ArmIK):
    """Differential IK of the arm alone, base at a task's pose (an :class:`~.ik.ArmIK`).

    A 6-D frame task on the ``palm`` site (hand down, closing axis at the commanded yaw), a
    posture task towards :data:`HOME_POSTURE`, joint-range and Franka joint-speed limits. It
    keeps its own joint state :attr:`q` (integrated from the previous target, not measured):
    :meth:`set_target` then :meth:`step` once per control step.

    Args:
        base_pos: (3,) world position of ``link0``.
        base_quat: (4,) its wxyz orientation.
        dt: Control step, seconds (each step integrates over it; it scales only the velocity
            limits).
        iterations: QP solves per control step.
    """

    def __init__(
        self, base_pos: ArrayLike, base_quat: ArrayLike, dt: float, iterations: int = 1
    ) -> None:
        model = kinematic_model(
            _robot_spec(with_fingers=False), "link0", base_pos, base_quat, "ik/"
        )
        vel = {f"ik/{j}": v for j, v in zip(ARM_JOINTS, _VEL_LIMIT, strict=True)}
        super().__init__(
            model, "ik/palm", HOME_POSTURE, dt=dt, orientation_cost=0.3, posture_cost=1e-3,
            max_velocity=vel, iterations=iterations, damping=1e-4,
        )  # fmt: skip
        self.q = np.asarray(HOME_POSTURE, dtype=float)  # (7,) the IK's joint state
        self._pos = np.zeros(3)
        self._rot = np.eye(3)
        self.yaw_offset = self._yaw_offset()

    def _yaw_offset(self) -> float:
        """The multiple of pi added to commanded yaws so that yaw 0 sits mid-range of joint 7.

        The fingers are symmetric, so the palm's x axis is defined up to a half turn; the base
        faces the workspace from different sides per task, and without the offset yaw 0 could
        need joint 7 beyond its +-2.9 rad limit. A constant offset leaves every commanded *change*
        of yaw, hence every carried object's rotation, as commanded.
        """
        rot = self.site_pose(HOME_POSTURE)[1]
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        return float(math.pi * round(yaw / math.pi))

    def set_state(self, q: ArrayLike) -> None:
        """Restart the IK's joint state at ``q`` (7,)."""
        self.q = np.asarray(q, dtype=float).copy()

    def set_target(self, pos: ArrayLike, yaw: float) -> None:
        """Palm target: ``pos`` (3,) world, hand down, closing axis at ``yaw`` (commands' frame)."""
        self._pos = np.asarray(pos, dtype=float).copy()
        self._rot = yaw_down_rotation(float(yaw) + self.yaw_offset)

    def step(self, iterations: int | None = None) -> np.ndarray:
        """Move the joint state towards the target; returns the (7,) joint targets."""
        self.q = self.solve(self.q, self._pos, self._rot, iterations)
        return self.q.copy()

    def error(self) -> np.ndarray:
        """(3,) position error of the palm site (target minus reached) at the joint state."""
        return self._pos - self.site_pose(self.q)[0]


# ------------------------------------------------------------------------------------ hand
class PandaHand(OneArmWelds):
    """Runtime handle on the Panda in one compiled scene (see module docstring).

    Args:
        model, data: The compiled scene and its data.
        objects: Graspable object bodies (each has a ``grasp_<obj>`` weld on ``panda/palm``).
        control_dt: Seconds per control step (the IK's velocity limits).
    """

    reach: float = PANDA_REACH

    def __init__(
        self, model: Any, data: Any, objects: Sequence[str], control_dt: float = CONTROL_DT
    ) -> None:
        self.model, self.data = model, data
        self.objects = tuple(objects)
        self.holding = None
        base = model.body(f"{PREFIX}link0")  # attached to the world: its model pose is the base
        self.ik = PandaIK(base.pos, base.quat, control_dt)
        self.control_dt = float(control_dt)
        self.palm = model.body(f"{PREFIX}palm").id
        self.hand_body = model.body(f"{PREFIX}hand").id
        self.qadr = np.array([model.joint(f"{PREFIX}{j}").qposadr[0] for j in ARM_JOINTS])  # (7,)
        self.dadr = np.array([model.joint(f"{PREFIX}{j}").dofadr[0] for j in ARM_JOINTS])  # (7,)
        self.arm_act = np.array([model.actuator(f"{PREFIX}{j}").id for j in ARM_JOINTS])  # (7,)
        self.finger_act = model.actuator(f"{PREFIX}fingers").id
        self.finger_qadr = np.array(
            [model.joint(f"{PREFIX}finger_joint{i}").qposadr[0] for i in (1, 2)]
        )  # (2,)
        self.finger_geoms = tuple(
            frozenset(np.flatnonzero(model.geom_bodyid == model.body(f"{PREFIX}{b}").id).tolist())
            for b in ("leftfinger", "rightfinger")
        )
        self.obj_body = {o: model.body(o).id for o in self.objects}
        self.weld = {o: model.equality(f"grasp_{o}").id for o in self.objects}
        self._home: dict[tuple[float, ...], np.ndarray] = {}
        self._grip = 0.0  # finger slide at the grasp, metres
        self._filtered = np.zeros(3)  # (3,) filtered palm target while holding

    def set_control_dt(self, dt: float) -> None:
        """The scene's control step, seconds: the IK integrates (and limits velocities) over it."""
        self.control_dt = float(dt)
        self.ik.dt = float(dt)

    # ----------------------------------------------------------------- commands
    def command(self, pos: ArrayLike, yaw: float, opening: float) -> None:
        """IK towards the palm target (``pos`` world, ``yaw`` about world z, hand down); finger
        actuator to half the total ``opening`` (clipped to the 150 mm stroke)."""
        target = np.asarray(pos, dtype=float)
        if self.holding is not None:
            # The controller's grasp goal follows the object, which is welded to the palm: a
            # loop with no anchor, which the stiff arm (~60 rad/s) plus the controller's 40 ms
            # velocity lead make unstable (the gain exceeds 1 above 2 / lead = 50 rad/s). A
            # first-order filter slower than the lead keeps it stable; it only delays carries.
            self._filtered += (target - self._filtered) * (self.ik.dt / _HOLD_FILTER_S)
            target = self._filtered
        else:
            self._filtered = target.copy()
        self.ik.set_target(target, yaw)
        self.data.ctrl[self.arm_act] = self.ik.step()
        stroke = min(max(0.5 * float(opening), 0.0), FINGER_STROKE)
        if self.holding is not None:
            # A held object is welded to the palm: squeezing it harder than the grip width would
            # only fight the weld, so the fingers hold the width they had at the grasp, like the
            # real hand's grasp at a set width.
            stroke = max(stroke, self._grip)
        self.data.ctrl[self.finger_act] = stroke

    def touching(self, obj: str) -> tuple[bool, bool]:
        left, right = contact_sides(self.model, self.data, self.obj_body[obj], self.finger_geoms)
        return left, right

    def attach(self, obj: str) -> None:
        weld_at_current_pose(self.model, self.data, self.weld[obj], self.palm, self.obj_body[obj])
        self.holding = obj
        self._grip = float(self.data.qpos[self.finger_qadr[0]])

    def home_configuration(self, pos: Sequence[float]) -> np.ndarray:
        """(7,) joints putting the palm at ``pos``, yaw 0, from :data:`HOME_POSTURE` (cached)."""
        key = tuple(float(v) for v in pos)
        if key not in self._home:
            self.ik.set_state(HOME_POSTURE)
            self.ik.set_target(key, 0.0)
            q = self.ik.step(300)
            err = float(np.linalg.norm(self.ik.error()[:3]))
            if err > 1e-3:
                raise SimError(
                    f"embodiment 'panda': home {key} is out of reach ({err * 1e3:.1f} mm)"
                )
            self._home[key] = q
        return self._home[key]

    def set_home(self, pos: Sequence[float]) -> None:
        """Arm at rest in the home configuration for ``pos``, fingers closed, servos on target."""
        q = self.home_configuration(pos)
        d = self.data
        d.qpos[self.qadr] = q
        d.qvel[self.dadr] = 0.0
        d.qpos[self.finger_qadr] = 0.0
        d.ctrl[self.arm_act] = q
        d.ctrl[self.finger_act] = 0.0
        self.ik.set_state(q)

    # ----------------------------------------------------------------- state
    @property
    def position(self) -> np.ndarray:
        """(3,) palm point (between the finger bases), world frame."""
        return self.data.xpos[self.palm]

    @property
    def yaw(self) -> float:
        """Palm yaw about world z in the commands' convention (:meth:`PandaIK._yaw_offset`)."""
        yaw = yaw_of(self.data.xquat[self.palm]) - self.ik.yaw_offset
        return (yaw + math.pi) % (2.0 * math.pi) - math.pi

    @property
    def opening(self) -> float:
        """Total gap between the finger pads, metres (they touch at 0)."""
        return float(self.data.qpos[self.finger_qadr].sum())

    @property
    def q_cmd(self) -> np.ndarray:
        """(7,) the IK's current joint targets."""
        return self.ik.q

    @property
    def entity_bodies(self) -> tuple[int, ...]:
        return (self.palm,)

    @property
    def entity_root_bodies(self) -> tuple[int, ...]:
        return (self.hand_body,)

    def action(self) -> np.ndarray:
        """(8,) joint targets of joints 1-7 (rad) and the commanded total opening (m)."""
        d = self.data
        return np.array([*d.ctrl[self.arm_act], 2.0 * float(d.ctrl[self.finger_act])])

    def proprio(self) -> np.ndarray:
        """(8,) joint positions of joints 1-7 (rad) and the measured total opening (m)."""
        return np.array([*self.data.qpos[self.qadr], self.opening])


class Panda(Embodiment):
    """The Franka Panda (see module docstring)."""

    name: ClassVar[str] = "panda"
    end_effectors: ClassVar[tuple[str, ...]] = ("gripper",)
    action_names: ClassVar[tuple[str, ...]] = (*ARM_JOINTS, "gripper")
    proprio_names: ClassVar[tuple[str, ...]] = (*ARM_JOINTS, "gripper")
    tasks: ClassVar[tuple[str, ...]] = tuple(BASE_POSES)

    def add_to(self, spec: Any, task: str, objects: Sequence[str]) -> None:
        """Attach the arm at ``task``'s base pose and one inactive grasp weld per object."""
        self.check_task(task)
        # Pyramidal friction cones (MuJoCo's default) in the Panda's scenes: with the scenes'
        # elliptic cones and impratio 2, an object welded to the stiff arm while it still rested
        # on the table drove the arm unstable (106 mm excursions in a 2 s hold-and-lift test,
        # 5 mm with pyramidal cones). The gripper's scenes keep their options.
        spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
        _attach(spec, task)
        for obj in objects:
            spec.add_equality(
                name=f"grasp_{obj}", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                name1=f"{PREFIX}palm", name2=obj, active=False, solref=[0.01, 1.0],
            )  # fmt: skip

    def bind(self, model: Any, data: Any, objects: Sequence[str]) -> PandaHand:
        return PandaHand(model, data, objects)


EMBODIMENT = Panda
