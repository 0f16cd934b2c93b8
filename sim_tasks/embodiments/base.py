"""The embodiment protocol: a robot definition (:class:`Embodiment`) and its runtime handle (:class:`Hand`).

A scene is built for one embodiment (``Scene(variation, embodiment="so101")``); the scripted
controller and :func:`sim_tasks.controller.apply_command` talk only to the :class:`Hand`, so the
same plans run on the floating mocap gripper and on the arms (issue 18). The split follows
mink/dm_control: the :class:`Embodiment` is a stateless definition that puts the robot into a
scene's :class:`mujoco.MjSpec` (:meth:`Embodiment.add_to`) and binds a compiled model
(:meth:`Embodiment.bind`); the :class:`Hand` holds one (model, data) pair's state.

Commands are always an end-effector target in the world frame: ``command(pos (3,), yaw, opening)``
(metres, radians, total finger opening in metres). Arms turn it into joint targets by IK each
control step (:mod:`sim_tasks.embodiments.ik`) and write their own actuators' ``ctrl``; the
recorded ``action()`` and ``proprio()`` are then the robot's own joint targets and joint positions,
named by :attr:`Embodiment.action_names` and :attr:`Embodiment.proprio_names`.

Grasps are the weld-at-closure rule of the mocap gripper for every embodiment: a closing command
with both fingers touching an object activates the inactive weld equality ``grasp_<obj>`` (one
per (end effector, object), added by ``add_to``) at the current relative pose
(:func:`weld_at_current_pose`); an opening command deactivates it.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from .._gl import mujoco
from ..errors import SimError

#: A commanded finger opening below this (metres) is a closing command: it welds an object both
#: fingers touch; at or above it, a held object is released (:func:`sim_tasks.controller.apply_command`).
GRASP_CLOSE_BELOW = 0.01


def yaw_of(quat: np.ndarray) -> float:
    """Yaw (rotation about world z), radians, of a wxyz quaternion."""
    w, x, y, z = quat
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def weld_at_current_pose(model: Any, data: Any, eq: int, body1: int, body2: int) -> None:
    """Activate weld equality ``eq`` holding ``body2`` at its current pose relative to ``body1``.

    ``eq_data`` of a weld is (anchor (3,), relpos (3,), relquat (4,), torquescale): the anchor is
    put at body2's origin and relpos/relquat give body2's pose in body1's frame.
    """
    qinv = np.zeros(4)
    mujoco.mju_negQuat(qinv, data.xquat[body1])
    relpos = np.zeros(3)
    mujoco.mju_rotVecQuat(relpos, data.xpos[body2] - data.xpos[body1], qinv)
    relquat = np.zeros(4)
    mujoco.mju_mulQuat(relquat, qinv, data.xquat[body2])
    model.eq_data[eq, 0:3] = 0.0  # anchor at body2's origin
    model.eq_data[eq, 3:6] = relpos  # pose of body2 (object) in body1 (hand) frame
    model.eq_data[eq, 6:10] = relquat
    data.eq_active[eq] = 1


def subtree_bodies(model: Any, root: int) -> tuple[int, ...]:
    """Ids of ``root`` and every body below it in the kinematic tree."""
    parent = np.asarray(model.body_parentid)
    out = []
    for b in range(model.nbody):
        a = b
        while a != root and a != 0:
            a = int(parent[a])
        if a == root:
            out.append(b)
    return tuple(out)


def contact_sides(
    model: Any, data: Any, obj_body: int, sides: Sequence[frozenset[int]]
) -> list[bool]:
    """For each set of finger geom ids, whether one of them touches a geom of body ``obj_body``."""
    n = data.ncon
    if n == 0:
        return [False] * len(sides)
    geoms = data.contact.geom[:n]  # (n, 2)
    bodies = model.geom_bodyid[geoms]  # (n, 2)
    on_obj = (bodies == obj_body).any(axis=1)
    pairs = geoms[on_obj]  # (k, 2) contacts with the object
    flat = set(pairs.ravel().tolist())
    return [bool(flat & s) for s in sides]


class Hand(abc.ABC):
    """Runtime handle on a robot in one compiled (model, data) pair (see module docstring).

    Attributes a subclass sets in ``__init__``:
        model, data: The compiled scene and its data.
        objects: Names of the graspable object bodies.
        holding: The object welded to the active end effector, or None.
        reach: Distance, metres, from :attr:`position` down to the fingertips' bottom when the
            end effector points down: the controller descends to ``support + clearance + reach``.
    """

    model: Any
    data: Any
    objects: tuple[str, ...]
    holding: str | None
    reach: float
    control_dt: float = 1.0 / 60.0

    def set_control_dt(self, dt: float) -> None:
        """The scene's control step, seconds (the scene calls it after ``bind``; arms scale
        their IK velocity limits by it)."""
        self.control_dt = float(dt)

    # ----------------------------------------------------------------- commands
    @abc.abstractmethod
    def command(self, pos: ArrayLike, yaw: float, opening: float) -> None:
        """Drive the active end effector towards ``pos`` (3,) world, ``yaw`` about world z, and
        the total finger opening ``opening`` (metres)."""

    @abc.abstractmethod
    def touching(self, obj: str) -> tuple[bool, bool]:
        """Whether the (left, right) finger of the active end effector touches ``obj``."""

    @abc.abstractmethod
    def attach(self, obj: str) -> None:
        """Weld ``obj`` to the active end effector at their current relative pose."""

    @abc.abstractmethod
    def release(self) -> str | None:
        """Deactivate the grasp weld (if any); returns the released object's name."""

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget grasps (every grasp weld inactive); call after ``mj_resetData``."""

    @abc.abstractmethod
    def set_home(self, pos: Sequence[float]) -> None:
        """Put the robot at rest in its home configuration with the end effector at ``pos``."""

    def use(self, arm: str | None) -> None:
        """Which end effector the next commands drive (bimanual robots); others ignore it."""
        return None

    # ----------------------------------------------------------------- state
    @property
    @abc.abstractmethod
    def position(self) -> np.ndarray:
        """(3,) world position of the active end effector's grasp point."""

    @property
    @abc.abstractmethod
    def yaw(self) -> float:
        """Yaw of the active end effector about world z, radians."""

    @property
    @abc.abstractmethod
    def opening(self) -> float:
        """Total gap between the active end effector's finger pads, metres."""

    @property
    @abc.abstractmethod
    def entity_bodies(self) -> tuple[int, ...]:
        """One body id per end effector (``Embodiment.end_effectors`` order): its tracked point."""

    @property
    @abc.abstractmethod
    def entity_root_bodies(self) -> tuple[int, ...]:
        """One body id per end effector whose subtree's geoms render as that entity's mask
        (fingers and gripper housing; arm links above it render as occluders)."""

    @abc.abstractmethod
    def action(self) -> np.ndarray:
        """(A,) the robot's own current command (``Embodiment.action_names``)."""

    @abc.abstractmethod
    def proprio(self) -> np.ndarray:
        """(P,) the robot's own state (``Embodiment.proprio_names``)."""

    def holding_flag(self) -> float:
        """1.0 while an object is welded to the hand, else 0.0."""
        return float(self.holding is not None)


class OneArmWelds(Hand):
    """A one-end-effector :class:`Hand` whose grasps are the welds ``weld[obj]``.

    The weld-at-closure rule's release and reset, shared by the gripper, the SO-101 and the
    Panda (ALOHA keeps one weld table per arm). Subclasses set ``data``, ``weld`` (object name
    -> weld equality id) and ``holding``.
    """

    data: Any
    weld: dict[str, int]

    def release(self) -> str | None:
        """Deactivate the grasp weld (if any); returns the released object's name."""
        obj = self.holding
        if obj is not None:
            self.data.eq_active[self.weld[obj]] = 0
            self.holding = None
        return obj

    def reset(self) -> None:
        """Forget grasps (every grasp weld inactive); call after ``mj_resetData``."""
        for eq in self.weld.values():
            self.data.eq_active[eq] = 0
        self.holding = None


class Embodiment(abc.ABC):
    """A robot definition: how it enters a scene and how a compiled model is bound to a :class:`Hand`.

    Stateless: one instance may build and bind many scenes.

    Class attributes to set in a subclass:
        name: Registry name (``watchdog generate --embodiment NAME``).
        end_effectors: Entity names of the end effectors, in entity order (after the objects).
        action_names: Names of the (A,) recorded actions.
        proprio_names: Names of the (P,) recorded proprioception.
        tasks: Scene names this robot has a base pose for (empty: every scene).
    """

    name: ClassVar[str]
    end_effectors: ClassVar[tuple[str, ...]] = ("gripper",)
    action_names: ClassVar[tuple[str, ...]]
    proprio_names: ClassVar[tuple[str, ...]]
    tasks: ClassVar[tuple[str, ...]] = ()

    def worldbody_xml(self, task: str, home: Sequence[float]) -> str:
        """MJCF bodies written into the scene's ``<worldbody>`` text (before the objects).

        Only the mocap gripper uses this (its bodies keep their place in the body order, so the
        gripper datasets stay bit-identical); arms enter through :meth:`add_to`.
        """
        return ""

    def model_xml(self, task: str, objects: Sequence[str]) -> str:
        """MJCF sections after ``</worldbody>`` (equalities, actuators); see :meth:`worldbody_xml`."""
        return ""

    @abc.abstractmethod
    def add_to(self, spec: Any, task: str, objects: Sequence[str]) -> None:
        """Put the robot into ``spec`` (a :class:`mujoco.MjSpec`) for ``task``.

        Adds the robot at the task's base pose and one inactive weld equality ``grasp_<obj>``
        (``<ee>_grasp_<obj>`` for several end effectors) per (end effector, object). Called
        before a :class:`~sim_tasks.mjcf.SceneVariation` edits the spec, so distractors stay the
        last bodies.
        """

    @abc.abstractmethod
    def bind(self, model: Any, data: Any, objects: Sequence[str]) -> Hand:
        """The runtime handle on this robot in a compiled scene."""

    def home(self, task: str, default: Sequence[float]) -> tuple[float, float, float]:
        """The end-effector home position on ``task`` (default: the scene's, ``default``).

        A robot that cannot reach the scene's home (the small SO-101) gives its own; the scene
        homes the robot there at reset and :meth:`assign_arms` should put it in the plan.
        """
        x, y, z = (float(v) for v in default)
        return (x, y, z)

    def assign_arms(self, plan: Any, scene: Any) -> Any:
        """Adapt a nominal plan to the robot; default: unchanged.

        Bimanual robots fill ``PickPlace.arm`` (the arm that reaches each object best); a robot
        may also set its own motion parameters (``home``, ``hover_height``), never the targets,
        so the task and its check stay the same.

        Args:
            plan: The scene's nominal :class:`~sim_tasks.plan.Plan` (edit it or return a new one).
            scene: The reset scene (object positions are known).
        """
        return plan

    def check_available(self) -> None:
        """Raise a one-line SimError naming the missing asset package, if any (default: none)."""
        return None

    def check_task(self, task: str) -> None:
        """Raise a one-line SimError if this robot has no base pose for ``task``."""
        if self.tasks and task not in self.tasks:
            raise SimError(
                f"embodiment {self.name!r} has no set-up for task {task!r} (it supports: "
                f"{', '.join(self.tasks)})"
            )
