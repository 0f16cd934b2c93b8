"""Runtime handle on the mocap-driven parallel gripper built by :func:`sim_tasks.mjcf.gripper_body`.

Grasps use real finger contacts *and* a weld: when both fingers touch the object, the weld
equality ``grasp_<obj>`` gets the current hand-to-object pose written into ``eq_data`` and is
activated, so a grasp cannot slip during fast carries; releasing deactivates it at that exact
step. An object that is not between the fingers at closure is simply not picked.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._gl import mujoco
from .mjcf import GRIPPER_FINGER_GAP, GRIPPER_MAX_STROKE


def yaw_of(quat: np.ndarray) -> float:
    """Yaw (rotation about world z), radians, of a wxyz quaternion."""
    w, x, y, z = quat
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class Gripper:
    """Commands and state of the gripper in one (model, data) pair.

    Args:
        model: The compiled scene model.
        data: Its data.
        objects: Names of the graspable object bodies (each has a ``grasp_<name>`` weld).
    """

    def __init__(self, model: Any, data: Any, objects: Sequence[str]) -> None:
        self.model, self.data = model, data
        self.mocap = int(model.body("gripper_mocap").mocapid[0])
        self.hand = model.body("hand").id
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
        m, d = self.model, self.data
        b = self.obj_body[obj]
        qinv = np.zeros(4)
        mujoco.mju_negQuat(qinv, d.xquat[self.hand])
        relpos = np.zeros(3)
        mujoco.mju_rotVecQuat(relpos, d.xpos[b] - d.xpos[self.hand], qinv)
        relquat = np.zeros(4)
        mujoco.mju_mulQuat(relquat, qinv, d.xquat[b])
        eq = self.weld[obj]
        m.eq_data[eq, 0:3] = 0.0  # anchor at body2's origin
        m.eq_data[eq, 3:6] = relpos  # pose of body2 (object) in body1 (hand) frame
        m.eq_data[eq, 6:10] = relquat
        d.eq_active[eq] = 1
        self.holding = obj

    def release(self) -> str | None:
        """Deactivate the grasp weld (if any); returns the released object's name."""
        obj = self.holding
        if obj is not None:
            self.data.eq_active[self.weld[obj]] = 0
            self.holding = None
        return obj

    def reset(self) -> None:
        for eq in self.weld.values():
            self.data.eq_active[eq] = 0
        self.holding = None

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

    def action(self) -> np.ndarray:
        """(5,) command: mocap xyz, mocap yaw, commanded finger opening."""
        d = self.data
        opening = 2.0 * (GRIPPER_FINGER_GAP + float(d.ctrl[self.actuator]))
        return np.array([*d.mocap_pos[self.mocap], self.cmd_yaw, opening])

    def proprio(self) -> np.ndarray:
        """(6,) state: palm xyz, yaw, finger opening, holding flag."""
        return np.array([*self.position, self.yaw, self.opening, float(self.holding is not None)])
