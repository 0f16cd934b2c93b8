"""``gripper``: the floating two-finger mocap gripper (the fast default for unit tests).

Its bodies come from :func:`sim_tasks.mjcf.gripper_body` and :func:`sim_tasks.mjcf.gripper_constraints`
written into the scene's XML text (:meth:`Embodiment.worldbody_xml`), in the same place as before
issue 18, so every gripper dataset is bit-identical to the ones recorded before the protocol.

Grasps use real finger contacts *and* a weld: when both fingers touch the object, the weld
equality ``grasp_<obj>`` gets the current hand-to-object pose written into ``eq_data`` and is
activated, so a grasp cannot slip during fast carries; releasing deactivates it at that exact
step. An object that is not between the fingers at closure is simply not picked.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from .. import mjcf
from ..mjcf import GRIPPER_FINGER_GAP, GRIPPER_MAX_STROKE, GRIPPER_REACH
from .base import Embodiment, OneArmWelds, weld_at_current_pose, yaw_of


class Gripper(OneArmWelds):
    """Commands and state of the mocap gripper in one (model, data) pair.

    Args:
        model: The compiled scene model.
        data: Its data.
        objects: Names of the graspable object bodies (each has a ``grasp_<name>`` weld).
    """

    reach = GRIPPER_REACH

    def __init__(self, model: Any, data: Any, objects: Sequence[str]) -> None:
        self.model, self.data = model, data
        self.mocap = int(model.body("gripper_mocap").mocapid[0])
        self.hand = model.body("hand").id
        self.hand_qpos = int(model.jnt_qposadr[model.body("hand").jntadr[0]])
        self.finger_qpos = int(model.joint("finger_left").qposadr[0])
        self.finger_geoms = (model.geom("finger_left").id, model.geom("finger_right").id)
        self.actuator = model.actuator("fingers").id
        self.objects = tuple(objects)
        self.obj_body = {o: model.body(o).id for o in objects}
        self.weld = {o: model.equality(f"grasp_{o}").id for o in objects}
        self.holding: str | None = None
        self.cmd_yaw = 0.0

    # ----------------------------------------------------------------- commands
    def command(self, pos: ArrayLike, yaw: float, opening: float) -> None:
        """Set the mocap pose (palm centre xyz, yaw) and the total finger opening, metres."""
        d = self.data
        d.mocap_pos[self.mocap] = pos
        half = 0.5 * yaw
        d.mocap_quat[self.mocap] = (math.cos(half), 0.0, 0.0, math.sin(half))
        self.cmd_yaw = yaw
        stroke = 0.5 * opening - GRIPPER_FINGER_GAP
        d.ctrl[self.actuator] = min(max(stroke, 0.0), GRIPPER_MAX_STROKE)

    def touching(self, obj: str) -> tuple[bool, bool]:
        """Whether the (left, right) finger is in contact with ``obj``."""
        d = self.data
        n = d.ncon
        if n == 0:
            return False, False
        geoms = d.contact.geom[:n]  # (n, 2)
        bodies = self.model.geom_bodyid[geoms]  # (n, 2)
        on_obj = (bodies == self.obj_body[obj]).any(axis=1)
        left = bool((on_obj & (geoms == self.finger_geoms[0]).any(axis=1)).any())
        right = bool((on_obj & (geoms == self.finger_geoms[1]).any(axis=1)).any())
        return left, right

    def attach(self, obj: str) -> None:
        """Weld ``obj`` to the hand at their current relative pose."""
        weld_at_current_pose(self.model, self.data, self.weld[obj], self.hand, self.obj_body[obj])
        self.holding = obj

    def set_home(self, pos: Sequence[float]) -> None:
        """Put the hand and its mocap target at ``pos`` (yaw 0, fingers closed)."""
        a = self.hand_qpos
        self.data.qpos[a : a + 3] = pos
        self.data.qpos[a + 3 : a + 7] = (1.0, 0.0, 0.0, 0.0)
        self.data.mocap_pos[self.mocap] = pos
        self.data.mocap_quat[self.mocap] = (1.0, 0.0, 0.0, 0.0)

    # ----------------------------------------------------------------- state
    @property
    def position(self) -> np.ndarray:
        """(3,) palm centre, world frame."""
        return self.data.xpos[self.hand]

    @property
    def yaw(self) -> float:
        return yaw_of(self.data.xquat[self.hand])

    @property
    def opening(self) -> float:
        """Total gap between the finger pads, metres."""
        return 2.0 * (GRIPPER_FINGER_GAP + float(self.data.qpos[self.finger_qpos]))

    @property
    def entity_bodies(self) -> tuple[int, ...]:
        return (self.hand,)

    @property
    def entity_root_bodies(self) -> tuple[int, ...]:
        return (self.hand,)  # palm, wrist and fingers: every geom of the gripper

    def action(self) -> np.ndarray:
        """(5,) command: mocap xyz, mocap yaw, commanded finger opening."""
        d = self.data
        opening = 2.0 * (GRIPPER_FINGER_GAP + float(d.ctrl[self.actuator]))
        return np.array([*d.mocap_pos[self.mocap], self.cmd_yaw, opening])

    def proprio(self) -> np.ndarray:
        """(6,) state: palm xyz, yaw, finger opening, holding flag."""
        return np.array([*self.position, self.yaw, self.opening, float(self.holding is not None)])


class MocapGripper(Embodiment):
    """The floating parallel gripper (see module docstring); every task."""

    name: ClassVar[str] = "gripper"
    end_effectors: ClassVar[tuple[str, ...]] = ("gripper",)
    action_names: ClassVar[tuple[str, ...]] = (
        "mocap_x",
        "mocap_y",
        "mocap_z",
        "mocap_yaw",
        "finger_opening_cmd",
    )
    proprio_names: ClassVar[tuple[str, ...]] = (
        "palm_x",
        "palm_y",
        "palm_z",
        "palm_yaw",
        "finger_opening",
        "holding",
    )

    def worldbody_xml(self, task: str, home: Sequence[float]) -> str:
        return mjcf.gripper_body(home)

    def model_xml(self, task: str, objects: Sequence[str]) -> str:
        return mjcf.gripper_constraints(objects)

    def add_to(self, spec: Any, task: str, objects: Sequence[str]) -> None:
        """Nothing to add: the gripper is in the scene's XML text (:meth:`worldbody_xml`)."""
        return None

    def bind(self, model: Any, data: Any, objects: Sequence[str]) -> Gripper:
        return Gripper(model, data, objects)


EMBODIMENT = MocapGripper
