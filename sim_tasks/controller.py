"""Scripted pick-and-place controller: turns a :class:`~sim_tasks.plan.Plan` into mocap commands.

Each :class:`~sim_tasks.plan.PickPlace` task runs as a fixed sequence of phases:

``approach`` (hover above the object's predicted position) -> ``wait`` (only with a
``pick_region``: hover until the object is predicted inside it) -> ``descend`` -> ``close`` (the
weld engages as soon as both fingers touch) -> ``lift`` -> ``carry`` (hover above the target,
turning to the target yaw) -> ``lower`` (``place`` only) -> ``release`` -> ``retreat``. After the
last task the gripper goes ``home``; then :attr:`ScriptedController.done` is True.

Moves follow a minimum-jerk profile towards a goal that may move (the object on a belt): the goal
is re-evaluated every control step, predicted forward by the object's current velocity to the
phase's end. Durations are distance-based and divided by ``plan.speed``.

The controller only *computes* commands (:meth:`ScriptedController.command`, the 5-vector of
an episode's ``actions``); :func:`apply_command` applies one to the gripper with the grasp rule
every policy obeys (closing on an object welds it, opening releases it), so the scripted expert
and a learned policy act on the simulator through the same interface (issue #19).

Injector hooks: :attr:`phase` says what the controller is doing (e.g. ``phase.name == "carry"``
and ``phase.obj == "fork"``), :meth:`drop` lets go mid-task, and :attr:`next_task` says which
plan tasks may still be edited.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .embodiments.base import GRASP_CLOSE_BELOW, Hand, yaw_of
from .plan import PickPlace, Plan

if TYPE_CHECKING:
    from .scene import Scene

_PICK = ("approach", "wait", "descend", "close", "lift", "carry")
PLACE_PHASES = (*_PICK, "lower", "release", "retreat")
DROP_PHASES = (*_PICK, "release", "retreat")

# Nominal phase timing (speed 1): fixed durations in s, and for moves a speed in m/s with a floor.
_FIXED = {"descend": 0.7, "close": 0.45, "lower": 0.7, "release": 0.35, "retreat": 0.5, "lift": 0.6}
_MOVE_SPEED = 0.32
_MOVE_MIN = 0.7
_WAIT_TIMEOUT = 8.0
_PLACE_CLEARANCE = 0.004  # released this far above the target so the object settles, metres
_LAG = 0.04  # s; the hand trails the mocap target by about this (weld solref) when tracking
# GRASP_CLOSE_BELOW (from embodiments.base, re-exported): a commanded opening below it is a
# closing command; the scripted plan commands 0 to close and ``task.open_width`` (> it) otherwise.
__all__ = [
    "DROP_PHASES",
    "GRASP_CLOSE_BELOW",
    "PLACE_PHASES",
    "PhaseInfo",
    "ScriptedController",
    "apply_command",
    "minjerk",
]


def apply_command(gripper: Hand, action: np.ndarray) -> tuple[str, str] | None:
    """Apply one control command to the robot, with the grasp rule.

    Args:
        gripper: The scene's :class:`~sim_tasks.embodiments.base.Hand` (``scene.gripper``).
        action: (5,) end-effector target x, y, z (m, world), yaw (rad), total finger opening
            command (m). The mocap gripper takes it as its mocap pose; arms by IK.

    Returns:
        ``("grasp", obj)`` when a closing command welded ``obj`` (both fingers touch it, objects
        tried in entity order), ``("release", obj)`` when an opening command let go of it, else
        None.
    """
    x, y, z, yaw, opening = (float(v) for v in action)
    gripper.command((x, y, z), yaw, opening)
    if opening < GRASP_CLOSE_BELOW:
        if gripper.holding is None:
            for obj in gripper.objects:
                if all(gripper.touching(obj)):
                    gripper.attach(obj)
                    return ("grasp", obj)
        return None
    released = gripper.release()
    return None if released is None else ("release", released)


@dataclasses.dataclass(frozen=True)
class PhaseInfo:
    """What the controller is doing at a control step.

    Attributes:
        task_index: Index into ``plan.tasks`` (-1 before the first task and while going home).
        obj: The task's object, or None.
        name: Phase name (see module docstring), ``"home"`` or ``"done"``.
        step: Control step at which the phase started.
        holding: The object currently welded to the hand, or None.
    """

    task_index: int
    obj: str | None
    name: str
    step: int
    holding: str | None

    @property
    def carrying(self) -> str | None:
        """The object being carried (held during lift/carry/lower), else None."""
        if self.holding is not None and self.name in ("lift", "carry", "lower"):
            return self.holding
        return None


def minjerk(tau: float) -> float:
    """Minimum-jerk progress 10τ³ − 15τ⁴ + 6τ⁵ of τ clipped to [0, 1]."""
    tau = 0.0 if tau < 0.0 else 1.0 if tau > 1.0 else tau
    return tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class ScriptedController:
    """Executes a plan on a scene, one control step at a time.

    Args:
        scene: A reset scene.
        plan: The (possibly edited) plan; it is read lazily, task by task.
    """

    def __init__(self, scene: Scene, plan: Plan) -> None:
        self.scene = scene
        self.plan = plan
        self.gripper = scene.gripper
        self.dt = scene.control_dt
        self.events: list[dict[str, Any]] = []
        self.next_task = 0  # tasks[next_task:] have not started and may still be edited
        self._task: PickPlace | None = None
        self._task_index = -1
        self._phases: tuple[str, ...] = ()
        self._k = 0
        self._name = "start"
        self._phase_step = 0
        self._t = 0.0
        self._T = 0.0
        self._p0 = np.array(self.gripper.position, dtype=float)
        self._yaw0 = 0.0
        self._yaw = 0.0
        self._pos = self._p0.copy()
        self._opening = 0.0
        self._grasp_yaw = 0.0
        self._hand_obj_dz = 0.0  # hand z minus object z at the grasp
        self._yaw_goal = 0.0
        self._goal0 = self._p0.copy()
        self._dropped = False
        self._done = False
        self._step = 0
        self.gripper.command(self._pos, 0.0, 0.0)

    # ----------------------------------------------------------------- public state
    @property
    def done(self) -> bool:
        """True once every task ran and the gripper is home."""
        return self._done

    @property
    def phase(self) -> PhaseInfo:
        return PhaseInfo(
            self._task_index if self._task is not None else -1,
            None if self._task is None else self._task.obj,
            self._name,
            self._phase_step,
            self.gripper.holding,
        )

    @property
    def holding(self) -> str | None:
        return self.gripper.holding

    @property
    def phase_duration(self) -> float:
        """Planned duration of the current phase, s (for ``wait``: its timeout).

        Lets a step callback act a given fraction into a phase (e.g. drop halfway through a
        carry) without knowing the controller's timing rules.
        """
        return float(self._T)

    def drop(self) -> str | None:
        """Release the held object now and keep the fingers open for the rest of the task.

        The controller carries on with its plan (it does not notice), like a real open-loop
        script. Returns the dropped object's name, or None if nothing was held.
        """
        obj = self.gripper.release()
        if obj is not None:
            self._dropped = True
            self._log("drop", obj)
        return obj

    # ----------------------------------------------------------------- helpers
    def _log(self, event: str, obj: str | None) -> None:
        self.events.append(
            {"step": self._step, "event": event, "obj": obj, "task": self._task_index}
        )

    def _obj_state(self, obj: str) -> tuple[np.ndarray, np.ndarray]:
        """(3,) position and (3,) linear velocity of an object body."""
        return self.scene.body_pos(obj), self.scene.body_linvel(obj)

    def _hover_over(self, obj: str) -> np.ndarray:
        p = self.scene.body_pos(obj)
        return np.array([p[0], p[1], self.plan.hover_height])

    def _grasp_z(self, task: PickPlace) -> float:
        return self.scene.support_height(task.obj) + task.clearance + self.gripper.reach

    def _in_region(self, task: PickPlace) -> bool:
        if task.pick_region is None:
            return True
        x, y = self.scene.body_pos(task.obj)[:2]
        x0, x1, y0, y1 = task.pick_region
        return x0 <= x <= x1 and y0 <= y <= y1

    def _move_duration(self, goal: np.ndarray) -> float:
        dist = float(np.linalg.norm(goal - self._pos))
        return max(_MOVE_MIN, dist / _MOVE_SPEED) / self.plan.speed

    # ----------------------------------------------------------------- phase machine
    def _start_task(self) -> bool:
        if self.next_task >= len(self.plan.tasks):
            return False
        self._task_index = self.next_task
        self._task = self.plan.tasks[self.next_task]
        self.next_task += 1
        before = np.array(self.gripper.position)
        self.gripper.use(self._task.arm)  # bimanual robots: the arm the plan chose
        if not np.array_equal(before, self.gripper.position):
            # another end effector took over: its moves start where it is, not where the
            # previous one was (single-arm robots never get here)
            self._pos = np.array(self.gripper.position, dtype=float)
            self._yaw = self.gripper.yaw
        self._phases = PLACE_PHASES if self._task.release == "place" else DROP_PHASES
        self._k = -1
        self._dropped = False
        self._log("task_start", self._task.obj)
        return True

    def _enter(self, name: str) -> None:
        self._name = name
        self._phase_step = self._step
        self._t = 0.0
        self._p0 = self._pos.copy()
        self._yaw0 = self._yaw
        task = self._task
        if name == "home":
            self._T = self._move_duration(np.asarray(self.plan.home))
        elif name in ("approach", "carry"):
            assert task is not None
            goal = self._carry_goal(task) if name == "carry" else self._hover_over(task.obj)
            self._T = self._move_duration(goal)
        elif name == "wait":
            self._T = _WAIT_TIMEOUT
        else:
            self._T = _FIXED[name] / self.plan.speed
        self._yaw_goal = self._yaw0
        if name == "home":
            self._yaw_goal = 0.0
        if task is not None:
            self._enter_task_phase(name, task)
        self._goal0 = self._goal()

    def _enter_task_phase(self, name: str, task: PickPlace) -> None:
        if name == "approach":
            _, q = self.scene.body_pose(task.obj)
            obj_yaw = yaw_of(q)
            if task.obj in self.scene.round_objects:
                self._grasp_yaw = self._yaw  # any yaw grasps a round object: do not turn
            else:
                # Fingers close along the hand's x: align it with the object's body x (its narrow
                # side). The grasp is symmetric, so take the equivalent yaw (mod pi) nearest the
                # current one.
                delta = (obj_yaw - self._yaw + math.pi / 2) % math.pi - math.pi / 2
                self._grasp_yaw = self._yaw + delta
            self._hand_obj_dz = self._grasp_z(task) - float(self.scene.body_pos(task.obj)[2])
            self._yaw_goal = self._grasp_yaw
        elif name == "carry":
            self._yaw_goal = self._place_yaw(task)
        elif name == "release":
            self._log("release", task.obj)  # the opening command releases (apply_command)
        elif name == "lift" and self.gripper.holding is None:
            self._log("grasp_missed", task.obj)

    def _carry_goal(self, task: PickPlace) -> np.ndarray:
        x, y, z = task.target
        return np.array([x, y, max(self.plan.hover_height, z + self._hand_obj_dz + 0.02)])

    def _place_yaw(self, task: PickPlace) -> float:
        if task.yaw is None or self.gripper.holding is None:
            return self._grasp_yaw
        # keep the hand-object yaw offset of the grasp; pick the turn nearest the current yaw
        obj_yaw = yaw_of(self.scene.body_pose(task.obj)[1])
        return self._yaw + _wrap(task.yaw - obj_yaw)

    def _phase_finished(self) -> bool:
        task = self._task
        if self._name == "wait":
            assert task is not None
            return self._in_region(task) or self._t >= self._T
        return self._t >= self._T - 1e-9

    def command(self, step: int) -> np.ndarray:
        """This control step's (5,) command: mocap xyz, mocap yaw, finger opening.

        Advances the phase machine (reading the scene's state) but leaves the simulator alone:
        :func:`apply_command` applies the command, then :meth:`applied` tells the controller
        what the grasp rule did. Once :attr:`done` the last command is held.
        """
        self._step = step
        if not self._done and (self._name == "start" or self._phase_finished()):
            self._advance()
        if not self._done:
            self._t += self.dt
            self._track()
        return np.array([*self._pos, self._yaw, self._opening])

    def applied(self, result: tuple[str, str] | None) -> None:
        """Note what :func:`apply_command` did with this step's command (before the physics)."""
        if result is not None and result[0] == "grasp":
            obj = result[1]
            self._hand_obj_dz = float(self.gripper.position[2] - self.scene.body_pos(obj)[2])
            self._log("grasp", obj)

    def _advance(self) -> None:
        while True:
            if self._name == "home":
                self._done = True
                self._name = "done"
                self._log("done", None)
                return
            if self._task is None or self._k + 1 >= len(self._phases):
                if not self._start_task():
                    self._task = None
                    self._task_index = -1
                    self._enter("home")
                    return
            self._k += 1
            name = self._phases[self._k]
            if name == "wait" and (self._task is None or self._task.pick_region is None):
                continue
            self._enter(name)
            return

    def _goal(self) -> np.ndarray:
        """(3,) palm goal of the current phase; it moves with the object in tracking phases."""
        name, task = self._name, self._task
        if name == "home":
            return np.asarray(self.plan.home, dtype=float)
        assert task is not None
        if name in ("approach", "wait", "descend", "close"):
            p, v = self._obj_state(task.obj)
            lag = getattr(self.gripper, "track_lag", _LAG)  # the hand's own lag (arms: ~0)
            x, y = p[0] + v[0] * lag, p[1] + v[1] * lag
            if name in ("approach", "wait"):
                if task.pick_region is not None:  # wait at the region's entry, not upstream of it
                    x = min(max(x, task.pick_region[0]), task.pick_region[1])
                return np.array([x, y, self.plan.hover_height])
            return np.array([x, y, self._grasp_z(task)])
        if name in ("lift", "retreat"):
            return np.array([self._p0[0], self._p0[1], self.plan.hover_height])
        if name == "carry":
            return self._carry_goal(task)
        if name == "lower":
            x, y, z = task.target
            return np.array([x, y, z + self._hand_obj_dz + _PLACE_CLEARANCE])
        return self._p0  # release: stay

    def _track(self) -> None:
        """Set ``_pos``, ``_yaw`` and ``_opening`` for the current phase.

        Moves are ``goal(t) + (1 - s(t)) * (p0 - goal(0))`` with a minimum-jerk ``s``: the offset
        from a (possibly moving) goal decays smoothly, so at the phase's end the gripper is on the
        goal *and moving with it* (an object riding the belt).
        """
        name, task = self._name, self._task
        s = minjerk(self._t / self._T) if self._T > 0 else 1.0
        goal = self._goal()
        if name in ("wait", "close"):
            self._pos = goal
        else:
            self._pos = goal + (1.0 - s) * (self._p0 - self._goal0)
        self._yaw = self._yaw_goal + (1.0 - s) * (self._yaw0 - self._yaw_goal)
        if name == "home":
            self._opening = 0.0
            return
        assert task is not None
        held_phase = name in ("lift", "carry", "lower")
        if name == "close" or (held_phase and not self._dropped):
            self._opening = 0.0  # the weld engages when both fingers touch (apply_command)
        else:
            self._opening = task.open_width
