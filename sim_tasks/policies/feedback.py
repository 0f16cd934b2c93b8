"""A state-feedback expert and the task-state features it makes Markov (issue #19).

The scripted controller (:mod:`sim_tasks.controller`) is a clock-driven phase machine: once a
policy lags or misses a grasp, its command says "carry on" and stops being a correction, so it
cannot label DAgger rollouts (docs/gym.md, *Measured*). :class:`FeedbackExpert` decides from
the current state alone what to do next:

* the **next task** is the first task of the plan, in order, whose object does not pass the
  task check yet (``info["success_breakdown"]``: at its goal, resting, aligned; in its bin);
* **holding an object** (the grasp weld): carry it to its task's target (lift first when low
  and far, turn to the target yaw on the way, xy from the object's own offset to the target),
  lowering as it aligns (the same gate), and open within tolerance (``place``), or open above
  the bin (``drop``);
* **empty hand**: when low and far from the next object, rise first (fingers held as they are,
  so they do not sweep a placed object); hover above the object (on the conveyor: at the
  pick region's entry, with the object's velocity fed forward), turn to the grasp yaw and
  descend as it aligns (the height above the grasp a continuous function of the xy and yaw
  errors, :func:`_gate`), close at the grasp height; a close that welded nothing opens and
  retries (a round object a quarter turn further);
* everything placed: go home.

Moves are a saturated proportional law on the *measured* hand pose: the command is the hand's
pose plus the error to the sub-goal, clipped to :data:`STEP_M` metres (and :data:`STEP_RAD`
radians): with the hand trailing its mocap target by about 40 ms that is <= 0.5 m/s, the
scripted controller's peak (0.32 m/s mean of a minimum-jerk move). So the command is a function
of the state only (plus a retry flag after a missed grasp), the property DAgger needs: at any
state a policy visits, the expert's command there is the correction.

:func:`task_features` is what a policy sees (``features="task"``): privileged simulator state
(ground-truth object poses, the plan's targets and the task check) in the hand's frame, so
which object is next and where it goes are in the input.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..controller import GRASP_CLOSE_BELOW
from ..embodiments.base import yaw_of

STEP_M = 0.02  # m per control step the command may lead the measured hand (hand lag 40 ms)
STEP_RAD = 0.08  # rad per control step of yaw lead
GATE_XY = (0.003, 0.02)  # m: descend fully within the first, stay at hover beyond the second
GATE_YAW = (0.03, 0.3)  # rad, the same for the yaw error
YAW_TOL = 0.06  # rad: turned enough to set an object down
CLOSE_DZ = 0.004  # m above the grasp height: close
PLACE_XY_TOL = 0.006  # m object-to-target at the place height: open
RISE_XY = 0.04  # m: a hand below hover - RISE_DZ and further than this rises straight up
RISE_DZ = 0.03
SETTLE_XY = 0.015  # m: an object let go this close to its target is left to settle
CLOSE_TIMEOUT = 0.5  # s closed without a weld: open and retry
_LEAD = 0.04  # s of object velocity fed forward: the hand trails its command by about this

__all__ = ["FEATURE_DIM", "FeedbackExpert", "next_task", "task_features"]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _half_turn(a: float) -> float:
    """``a`` modulo pi into [-pi/2, pi/2): the parallel grasp is symmetric under a half turn."""
    return (a + math.pi / 2) % math.pi - math.pi / 2


def _gate(xy_err: float, yaw_err: float) -> float:
    """How far above the grasp (place) height to stay, 0 (aligned) .. 1 (at hover)."""
    gx = (xy_err - GATE_XY[0]) / (GATE_XY[1] - GATE_XY[0])
    gy = (yaw_err - GATE_YAW[0]) / (GATE_YAW[1] - GATE_YAW[0])
    return float(min(max(gx, gy, 0.0), 1.0))


def next_task(plan: Any, breakdown: dict[str, bool], scene: Any = None) -> int | None:
    """Index of the first plan task whose object fails the task check, or None (all done).

    With ``scene``, an object lying (not held) within :data:`SETTLE_XY` of its target counts as
    done too: just let go, it is still settling (or rocking) and fails the check for a moment;
    picking it up again at once would loop.
    """
    for i, t in enumerate(plan.tasks):
        if breakdown.get(t.obj, False):
            continue
        if scene is not None and scene.gripper.holding != t.obj:
            q = scene.body_pos(t.obj)
            if (
                np.hypot(q[0] - t.target[0], q[1] - t.target[1]) < SETTLE_XY
                and q[2] < t.target[2] + 0.02
            ):
                continue
        return i
    return None


class FeedbackExpert:
    """The state-feedback pick-and-place expert (module docstring) as ``policy(obs, info)``.

    Args:
        env: The environment it acts in (a :class:`~sim_tasks.envs.WatchdogEnv`, possibly
            wrapped): the expert reads the current scene, plan and hand from it each call,
            privileged state as the scripted controller does.
    """

    def __init__(self, env: Any) -> None:
        self.env = env
        self.reset()

    def bind(self, env: Any) -> FeedbackExpert:
        """Act in ``env`` from now on."""
        self.env = env
        return self

    def reset(self, seed: int = 0) -> None:
        """Forget the retry state (start of an episode)."""
        self._closed_s = 0.0
        self._retry = False
        self._turns = 0  # failed closes on the current object
        self._yaw0 = 0.0

    # ----------------------------------------------------------------- helpers
    @property
    def _sim(self) -> Any:
        from ..envs.env import unwrapped_env

        sim = unwrapped_env(self.env).sim
        assert sim is not None, "FeedbackExpert: reset the env first"
        return sim

    def __call__(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        """(5,) the command for this control step."""
        return self.command(info["success_breakdown"])

    act = __call__

    def command(self, breakdown: dict[str, bool]) -> np.ndarray:
        """(5,) mocap xyz, yaw, opening from the current scene state and its task check."""
        sim = self._sim
        scene, plan = sim.scene, sim.plan
        hand = scene.gripper
        p = np.array(hand.position, dtype=float)
        yaw = float(hand.yaw)
        opening = float(hand.opening)
        dt = scene.control_dt
        held = hand.holding
        hover = float(plan.hover_height)
        if held is not None:
            self._closed_s, self._retry, self._turns = 0.0, False, 0
            task = plan.task(held) if held in plan.objects else None
            if task is None:  # holding an object no task wants: put it down where it is
                return self._move(p, yaw, (p[0], p[1], hover), yaw, 0.0)
            return self._carry(scene, task, p, yaw, hover)
        i = next_task(plan, breakdown, scene)
        if i is None:
            goal = np.asarray(plan.home, float)
            if p[2] < hover - RISE_DZ:  # rise first, fingers as they are (a closing command
                # now would weld the object just released)
                goal = np.array([p[0], p[1], max(hover, goal[2])])
                return self._move(p, yaw, goal, yaw, max(opening, GRASP_CLOSE_BELOW + 1e-3))
            return self._move(p, yaw, goal, 0.0, 0.0)
        task = plan.tasks[i]
        q, v = scene.body_pos(task.obj), scene.body_linvel(task.obj)
        ox, oy = q[0] + v[0] * _LEAD, q[1] + v[1] * _LEAD
        in_region = True
        if task.pick_region is not None:
            x0, x1, y0, y1 = task.pick_region
            in_region = x0 <= q[0] <= x1 and y0 <= q[1] <= y1
            ox = min(max(ox, x0), x1)
        if task.obj in scene.round_objects:  # any yaw grasps it; after a failed close, turn
            # a quarter (a finger may have hit something: the conveyor's end stop)
            gyaw = yaw if self._turns == 0 else self._yaw0 + self._turns * math.pi / 2
        else:
            gyaw = yaw + _half_turn(yaw_of(scene.body_pose(task.obj)[1]) - yaw)
        z_grasp = scene.support_height(task.obj) + task.clearance + hand.reach
        xy_err = float(np.hypot(q[0] - p[0], q[1] - p[1]))
        hold_open = max(opening, GRASP_CLOSE_BELOW + 1e-3)
        if self._retry:  # a close that welded nothing: open, back up to hover, then try again
            if p[2] < hover - RISE_DZ:
                return self._move(p, yaw, (p[0], p[1], hover), yaw, task.open_width)
            self._retry = False
        if p[2] < hover - RISE_DZ and xy_err > RISE_XY:  # low and far (after a release): rise
            self._closed_s = 0.0
            return self._move(p, yaw, (p[0], p[1], hover), yaw, hold_open)
        if p[2] > z_grasp + CLOSE_DZ and self._closed_s == 0.0:
            # hover above the object turning to the grasp yaw, descending as it aligns (a
            # continuous gate, not a switch: what a regressing policy can imitate), tracking it
            g = 1.0 if not in_region else _gate(xy_err, abs(gyaw - yaw))
            z = z_grasp + (hover - z_grasp) * g
            return self._move(p, yaw, (ox, oy, z), gyaw, task.open_width)
        self._closed_s += dt  # at the grasp height: close (the weld engages on contact)
        if self._closed_s > CLOSE_TIMEOUT:
            self._closed_s, self._retry = 0.0, True
            if self._turns == 0:
                self._yaw0 = yaw
            self._turns += 1
        return self._move(p, yaw, (ox, oy, z_grasp), gyaw, 0.0)

    def _carry(self, scene: Any, task: Any, p: np.ndarray, yaw: float, hover: float) -> np.ndarray:
        q, quat = scene.body_pose(task.obj)
        tx, ty, tz = task.target
        dz = float(p[2] - q[2])  # hand above object centre, as grasped
        gx, gy = p[0] + (tx - q[0]), p[1] + (ty - q[1])  # hand xy that puts the object on target
        err = float(np.hypot(tx - q[0], ty - q[1]))
        gyaw = yaw
        if task.yaw is not None:
            gyaw = yaw + _half_turn(task.yaw - yaw_of(quat))
        z_carry = max(hover, tz + dz + 0.02)
        if task.release == "drop":
            if err < 0.015 and p[2] > z_carry - 0.03:
                return self._move(p, yaw, (gx, gy, z_carry), yaw, task.open_width)
            if p[2] < z_carry - RISE_DZ and err > RISE_XY:  # just grasped: lift first
                return self._move(p, yaw, (p[0], p[1], z_carry), yaw, 0.0)
            return self._move(p, yaw, (gx, gy, z_carry), gyaw, 0.0)
        z_place = tz + dz + 0.004
        if p[2] < z_carry - RISE_DZ and err > RISE_XY:  # just grasped: lift first
            return self._move(p, yaw, (p[0], p[1], z_carry), gyaw, 0.0)
        low = q[2] < tz + 0.008  # the object just above its resting height
        if err > PLACE_XY_TOL or abs(gyaw - yaw) > YAW_TOL or not low:
            # carry above the target, lowering as the object aligns (the same gate)
            z = z_place + (z_carry - z_place) * _gate(err, abs(gyaw - yaw))
            return self._move(p, yaw, (gx, gy, z), gyaw, 0.0)
        return self._move(p, yaw, (gx, gy, p[2]), yaw, task.open_width)  # open: release

    @staticmethod
    def _move(p: np.ndarray, yaw: float, goal: Any, gyaw: float, opening: float) -> np.ndarray:
        """Saturated P-law: the hand's pose plus the error, clipped to the step limits."""
        d = np.asarray(goal, float) - p
        n = float(np.linalg.norm(d))
        if n > STEP_M:
            d *= STEP_M / n
        dy = float(np.clip(gyaw - yaw, -STEP_RAD, STEP_RAD))
        return np.array([*(p + d), yaw + dy, float(opening)])


# ----------------------------------------------------------------------------- features
FEATURE_DIM = 25


def task_features(scene: Any, plan: Any, breakdown: dict[str, bool]) -> np.ndarray:
    """(FEATURE_DIM,) privileged task state in the hand's frame (``features="task"``).

    The next task is :func:`next_task` (first object in plan order not passing the task check);
    the features are: hand z, the holding flag, the hand's finger opening; the next object's
    position minus the hand (3), its velocity (3), its yaw relative to the hand modulo a half
    turn (cos, sin of 2x); the next task's target minus the hand (3) and minus the object (3);
    the next task's open width, clearance and release kind (place 0 / drop 1); the fraction of
    tasks done; whether the held object is the task's; the turn the object still needs to
    reach its target yaw (cos, sin of 2x; (1, 0) for round objects); whether it is inside the
    pick region (1 without one). A held object's task comes first. Zeros where no object is
    next (all done: the home position stands in for the target).
    """
    hand = scene.gripper
    p = np.array(hand.position, dtype=float)
    yaw = float(hand.yaw)
    held = hand.holding
    i = next_task(plan, breakdown, scene)
    f = np.zeros(FEATURE_DIM)
    f[0], f[1], f[2] = p[2], float(held is not None), float(hand.opening)
    n = len(plan.tasks)
    f[20] = (n if i is None else i) / max(n, 1)
    if i is None:
        f[11:14] = np.asarray(plan.home, float) - p
        return f
    task = plan.tasks[i]
    if held is not None and held in plan.objects:
        task = plan.task(held)  # what is in the hand decides what comes next
    q, quat = scene.body_pose(task.obj)
    f[3:6] = q - p
    f[6:9] = scene.body_linvel(task.obj)
    rel = 0.0 if task.obj in scene.round_objects else _wrap(yaw_of(quat) - yaw)
    f[9], f[10] = math.cos(2 * rel), math.sin(2 * rel)
    t = np.asarray(task.target, float)
    f[11:14] = t - p
    f[14:17] = t - q
    f[17], f[18], f[19] = task.open_width, task.clearance, float(task.release == "drop")
    f[21] = float(held == task.obj)
    if task.yaw is not None and task.obj not in scene.round_objects:
        turn = _wrap(task.yaw - yaw_of(quat))
        f[22], f[23] = math.cos(2 * turn), math.sin(2 * turn)
    else:
        f[22] = 1.0
    if task.pick_region is not None:
        x0, x1, y0, y1 = task.pick_region
        f[24] = float(x0 <= q[0] <= x1 and y0 <= q[1] <= y1)
    else:
        f[24] = 1.0
    return f
