"""The action modes of :class:`~sim_tasks.envs.env.WatchdogEnv` (issue #19: "the action is the
embodiment's joint targets, with an end-effector-delta option").

``"ee"`` (the default): the (5,) absolute end-effector command of every robot (x, y, z in
metres, world frame; yaw in radians; total finger opening in metres), the scripted expert's
command; arms follow it by their IK (:meth:`sim_tasks.embodiments.base.Hand.command`).

``"ee_delta"``: a (5,) bounded step of that command, ``(dx, dy, dz, dyaw, opening)``, applied to
the env's current commanded target (``target <- clip(target + (dx, dy, dz, dyaw), ee box)``,
the opening absolute). Bounds per control step (60 Hz): :data:`DELTA_XYZ` = 0.02 m on each of x,
y, z (1.2 m/s) and :data:`DELTA_YAW` = 0.2 rad (12 rad/s); the opening in [0, 0.2] m. The
target starts at the robot's end-effector state at reset (position, yaw, opening); on ALOHA it
restarts at the newly active arm's state when the scripted schedule hands over to the other arm.
The bounds leave the expert room: its largest steps (seeds 0 and 1 of both tasks) are 0.012 m
and 0.07 rad on the gripper, 0.016 m on the Panda, 0.012 m on ALOHA; the SO-101's command jumps
up to 0.07 m on single steps, which the bound spreads over a few steps. Env + expert succeeds in
this mode (``tests/test_envs.py::test_ee_delta_steps_the_target_and_the_expert_succeeds``).

``"joint"``: the robot's own actuator targets, the layout of the Episode's ``actions``
(``Embodiment.action_names``): SO-101 (6,) servo targets in rad (the last is the jaw); Panda
(8,) joints 1-7 in rad and the total finger opening command in m; ALOHA (14,) per arm (left,
right) six joints in rad and the left-finger slide in m. The box is the joints' range
(``jnt_range``) and the fingers' actuator range. The targets are written to the actuators
directly, bypassing the IK. For the mocap gripper the actuated degrees of freedom *are* the
5 mocap ones: ``"joint"`` is accepted and is the ``"ee"`` action (same space, same step).

The grasp rule is the same in every mode (weld at closure, :func:`sim_tasks.controller.apply_command`):
in ``"joint"`` mode the gripper joint target is converted to the total opening it commands
(:meth:`JointActions.opening`) and a commanded opening below 1 cm closes (welds an object both
fingers touch); a held object is released by a commanded opening of 1 cm or more that is also
wider than the grip (the Panda's own controller holds the fingers at the width they had at the
grasp, :meth:`PandaHand.command`, so its hold command is that width, not a closing one). On ALOHA
the rule applies to the arm that holds, else to the first arm (the scheduled one, then the other)
whose closing command has both fingers on an object.

``info["expert_action"]`` is the scripted expert's command in the env's mode
(:class:`~sim_tasks.envs.expert.ExpertPolicy` returns it unchanged): ``"ee_delta"`` its step
from the current target (clipped to the bounds), ``"joint"`` the joint targets the robot's IK
produces for the expert's end-effector command this step (the IK runs once per step, as in
``"ee"`` mode, warm-started from the last applied joint targets). Env + expert in ``"joint"``
mode therefore records the very Episode of ``"ee"`` mode (same digest; tested on the SO-101, the
Panda and ALOHA). In ``"ee_delta"`` the expert's step is the float64 step landing exactly on its
command where one exists: its episode follows ``"ee"`` mode's until a command no step reaches or
a jump the bound clips (``scripts/check_action_modes.py``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..embodiments.aloha import FINGER_MAX, FINGER_MIN, FINGER_OFFSET, AlohaHand
from ..embodiments.base import GRASP_CLOSE_BELOW, Hand, contact_sides
from ..embodiments.panda import FINGER_STROKE, PandaHand
from ..embodiments.so101 import SO101Hand
from ..errors import SimError

ACTION_MODES = ("ee", "ee_delta", "joint")
#: the absolute end-effector box: x, y in [-1, 1] m, z in [0, 1] m, yaw in [-4 pi, 4 pi], opening
#: in [0, 0.2] m (a box around both scenes' workspaces; the expert's commands stay inside it)
EE_LOW = np.array([-1.0, -1.0, 0.0, -4.0 * math.pi, 0.0])
EE_HIGH = np.array([1.0, 1.0, 1.0, 4.0 * math.pi, 0.2])
#: ``"ee_delta"`` bounds per control step: metres on each of x, y, z, and radians of yaw
DELTA_XYZ = 0.02
DELTA_YAW = 0.2
DELTA_LOW = np.array([-DELTA_XYZ, -DELTA_XYZ, -DELTA_XYZ, -DELTA_YAW, 0.0])
DELTA_HIGH = np.array([DELTA_XYZ, DELTA_XYZ, DELTA_XYZ, DELTA_YAW, 0.2])
#: a held object stays held while the commanded opening is within this of the grip (metres)
_GRIP_TOL = 1e-9

__all__ = [
    "ACTION_MODES",
    "DELTA_HIGH",
    "DELTA_LOW",
    "DELTA_XYZ",
    "DELTA_YAW",
    "EE_HIGH",
    "EE_LOW",
    "JointActions",
    "check_action_mode",
    "joint_actions",
]


def check_action_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`ACTION_MODES`, else a one-line SimError."""
    if mode not in ACTION_MODES:
        raise SimError(f"action_mode {mode!r}: choose one of {', '.join(ACTION_MODES)}")
    return mode


class JointActions:
    """Joint-target actions of one arm embodiment (see module docstring).

    Args:
        hand: A bound arm :class:`~sim_tasks.embodiments.base.Hand` (SO-101, Panda, ALOHA).

    Attributes:
        low, high: (A,) the box of the joint targets.
    """

    def __init__(self, hand: Hand) -> None:
        m = hand.model
        self.kind = type(hand).__name__
        if isinstance(hand, SO101Hand):
            rng = np.array([m.jnt_range[m.actuator_trnid[a, 0]] for a in hand.act])  # (6, 2)
            self.low, self.high = rng[:, 0].copy(), rng[:, 1].copy()
        elif isinstance(hand, PandaHand):
            rng = np.array([m.jnt_range[m.actuator_trnid[a, 0]] for a in hand.arm_act])
            self.low = np.append(rng[:, 0], 0.0)
            self.high = np.append(rng[:, 1], 2.0 * FINGER_STROKE)
        elif isinstance(hand, AlohaHand):
            lo, hi = [], []
            for s in ("left", "right"):
                arm = hand.arms[s]
                rng = np.array([m.jnt_range[m.actuator_trnid[a, 0]] for a in arm.ctrl])
                lo += [*rng[:, 0], FINGER_MIN]
                hi += [*rng[:, 1], FINGER_MAX]
            self.low, self.high = np.array(lo), np.array(hi)
        else:
            raise SimError(f"action_mode 'joint': no joint targets for {self.kind}")

    # ----------------------------------------------------------------- reading
    def opening(self, hand: Hand, q: np.ndarray, side: str | None = None) -> float:
        """Total finger opening (m) that joint targets ``q`` command (ALOHA: of arm ``side``)."""
        if isinstance(hand, SO101Hand):
            return float(np.interp(q[5], hand._jaw_q, hand._jaw_gap))
        if isinstance(hand, PandaHand):
            return float(q[7])
        assert isinstance(hand, AlohaHand)
        i = 0 if (side or hand.active) == "left" else 7
        return 2.0 * float(q[i + 6]) - FINGER_OFFSET

    def rule_opening(self, hand: Hand, q: np.ndarray) -> float:
        """The opening the grasp rule sees (module docstring); on ALOHA it picks the rule's arm
        (``hand.use``) first. A held object is kept while the command is no wider than the grip."""
        if isinstance(hand, AlohaHand):
            if hand.holding is not None:
                assert hand._holder is not None
                hand.active = hand._holder
            else:
                for side in (hand.active, *(s for s in ("left", "right") if s != hand.active)):
                    if self.opening(hand, q, side) < GRASP_CLOSE_BELOW:
                        arm = hand.arms[side]
                        if any(all(_touching(hand, arm.finger_geoms, o)) for o in hand.objects):
                            hand.active = side
                            break
        o = self.opening(hand, q)
        if hand.holding is not None and isinstance(hand, PandaHand):
            if o <= 2.0 * hand._grip + _GRIP_TOL:
                return 0.0  # the hold command (the grip width): still closed
        if hand.holding is not None and isinstance(hand, SO101Hand) and hand._jaw_hold is not None:
            # table setting holds the jaw at its angle at the weld (Setup.steady_grasp): that
            # angle is the hold command, however wide the object keeps the jaws
            if float(q[5]) <= hand._jaw_hold + _GRIP_TOL:
                return 0.0
        return o

    def restore_arm(self, hand: Hand, scheduled: str | None) -> None:
        """ALOHA: back to the schedule's arm after a step unless the other arm now holds (the
        scripted controller picks arms only at task starts, :meth:`AlohaHand.use`; the env
        calls this only when the step's schedule did not pick one)."""
        if isinstance(hand, AlohaHand) and scheduled is not None and hand.holding is None:
            hand.active = scheduled

    # ----------------------------------------------------------------- writing
    def write(self, hand: Hand, q: np.ndarray) -> None:
        """Write joint targets ``q`` to the actuators and the hand's command state (what its
        ``action()`` records and its IK warm-starts from)."""
        d = hand.data
        if isinstance(hand, SO101Hand):
            hand.q_cmd = q.copy()
            d.ctrl[hand.act] = q
        elif isinstance(hand, PandaHand):
            hand.ik.set_state(q[:7])
            d.ctrl[hand.arm_act] = q[:7]
            d.ctrl[hand.finger_act] = 0.5 * float(q[7])
        else:
            assert isinstance(hand, AlohaHand)
            for i, s in enumerate(("left", "right")):
                arm = hand.arms[s]
                arm.q_cmd = q[7 * i : 7 * i + 6].copy()
                arm.finger_cmd = float(q[7 * i + 6])
                d.ctrl[arm.ctrl] = arm.q_cmd
                d.ctrl[arm.finger_ctrl] = arm.finger_cmd


def _touching(hand: AlohaHand, sides: Any, obj: str) -> tuple[bool, bool]:
    left, right = contact_sides(hand.model, hand.data, hand.obj_body[obj], sides)
    return left, right


def joint_actions(hand: Hand) -> JointActions | None:
    """The joint-target adapter of ``hand``; None for the mocap gripper (its joints are the
    5 mocap DOF: ``"joint"`` is the ``"ee"`` action)."""
    if isinstance(hand, (SO101Hand, PandaHand, AlohaHand)):
        return JointActions(hand)
    return None
