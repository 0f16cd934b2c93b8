"""The plan: an explicit, editable list of pick-and-place tasks that the controller consumes.

A scene produces a nominal :class:`Plan` after ``reset`` (:meth:`Scene.make_plan`); the rollout then
passes it through an optional ``plan_hook`` before the scripted controller runs it. Failure
injectors edit the plan instead of the scenes:

==================  ===============================================================
failure             edit
==================  ===============================================================
misplacement        ``plan.offset_target("fork", (0.08, 0.0, 0.0))``
swap / inversion    ``plan.swap_targets("fork", "knife")`` (sorting: exchange bins)
missed_object       ``plan.remove("glass")``
order_violation     ``plan.reorder(["fork", "plate", "knife", "glass"])``
wrong_bin           ``plan.set_target("can", scene.bins["plastic_bin"], label="bin:plastic_bin")``
==================  ===============================================================

Every editing method works in place and returns the plan, so a hook may be a one-liner. Targets
are world coordinates in metres: the position the *object's centre* should have when the gripper
lets go of it (for ``release="drop"`` the object then falls from there).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from typing import Any, Literal

import numpy as np

from .errors import SimError

Release = Literal["place", "drop"]


@dataclasses.dataclass(frozen=True)
class PickPlace:
    """Pick one object and release it at a target.

    Attributes:
        obj: Entity name of the object to pick.
        target: (3,) world xyz, metres, of the object's centre at release.
        yaw: Object yaw about world z at release, radians; None keeps the grasp's yaw (round
            objects, bins).
        release: ``"place"`` lowers the object to ``target`` and opens; ``"drop"`` opens at
            ``target`` (above a bin) and lets it fall.
        label: What the target means, e.g. ``"left_of_plate"`` or ``"bin:metal_bin"``.
        pick_region: Optional (xmin, xmax, ymin, ymax): hover and wait until the object is
            predicted inside this region before descending (objects arriving on a belt).
        open_width: Total finger opening on approach, metres.
        clearance: Fingertip height above the support surface at the grasp, metres.
        arm: Which end effector picks the object (an entity name such as ``"left_gripper"``);
            None for single-arm robots. A bimanual embodiment fills it
            (:meth:`~sim_tasks.embodiments.base.Embodiment.assign_arms`) and the controller calls
            ``hand.use(arm)`` when the task starts.
    """

    obj: str
    target: tuple[float, float, float]
    yaw: float | None = None
    release: Release = "place"
    label: str = ""
    pick_region: tuple[float, float, float, float] | None = None
    open_width: float = 0.06
    clearance: float = 0.002
    arm: str | None = None

    def __post_init__(self) -> None:
        target = tuple(float(v) for v in self.target)
        if len(target) != 3 or not all(math.isfinite(v) for v in target):
            raise SimError(
                f"PickPlace({self.obj!r}): target must be 3 finite numbers, got {self.target!r}"
            )
        object.__setattr__(self, "target", target)
        if self.release not in ("place", "drop"):
            raise SimError(
                f"PickPlace({self.obj!r}): release must be 'place' or 'drop', got {self.release!r}"
            )
        if self.yaw is not None:
            object.__setattr__(self, "yaw", float(self.yaw))
        if self.pick_region is not None:
            region = tuple(float(v) for v in self.pick_region)
            if len(region) != 4 or region[0] > region[1] or region[2] > region[3]:
                raise SimError(
                    f"PickPlace({self.obj!r}): pick_region must be (xmin, xmax, ymin, ymax), got {self.pick_region!r}"
                )
            object.__setattr__(self, "pick_region", region)
        if not 0.0 < self.open_width <= 0.2:
            raise SimError(
                f"PickPlace({self.obj!r}): open_width {self.open_width} is outside (0, 0.2] m"
            )

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self) | {
            "target": list(self.target),
            "pick_region": None if self.pick_region is None else list(self.pick_region),
        }


@dataclasses.dataclass
class Plan:
    """An ordered list of :class:`PickPlace` tasks plus the motion parameters shared by all.

    The controller takes ``tasks[i]`` only when task ``i`` starts, so a step callback may still
    edit tasks that have not started (index >= ``controller.next_task``).

    Attributes:
        tasks: The tasks in execution order.
        home: (3,) world xyz of the gripper at the start and after the last task.
        hover_height: World z of the gripper (palm centre) while approaching and carrying.
        speed: Speed factor (1 = nominal); every phase duration is divided by it.
    """

    tasks: list[PickPlace]
    home: tuple[float, float, float]
    hover_height: float
    speed: float = 1.0

    def __post_init__(self) -> None:
        self.tasks = list(self.tasks)
        self.home = tuple(float(v) for v in self.home)  # type: ignore[assignment]
        if not 0.2 <= self.speed <= 5.0:
            raise SimError(f"Plan: speed {self.speed} is outside [0.2, 5]")

    # ----------------------------------------------------------------- queries
    @property
    def objects(self) -> list[str]:
        """Object names in task order."""
        return [t.obj for t in self.tasks]

    def index(self, obj: str) -> int:
        """Index of the (first) task that picks ``obj``."""
        for i, t in enumerate(self.tasks):
            if t.obj == obj:
                return i
        raise SimError(f"Plan: no task picks {obj!r} (tasks: {self.objects})")

    def task(self, obj: str) -> PickPlace:
        """The (first) task that picks ``obj``."""
        return self.tasks[self.index(obj)]

    # ----------------------------------------------------------------- edits (in place)
    def replace_task(self, obj: str, **changes: Any) -> Plan:
        """Replace fields of ``obj``'s task, e.g. ``replace_task("can", clearance=0.05)``."""
        i = self.index(obj)
        self.tasks[i] = dataclasses.replace(self.tasks[i], **changes)
        return self

    def set_target(self, obj: str, target: Sequence[float], *, label: str | None = None) -> Plan:
        """Send ``obj`` to a new world target (e.g. the other bin)."""
        old = self.task(obj)
        return self.replace_task(
            obj, target=tuple(target), label=old.label if label is None else label
        )

    def offset_target(self, obj: str, offset: Sequence[float]) -> Plan:
        """Add a (2,) or (3,) world offset, metres, to ``obj``'s target (misplacement)."""
        off = np.zeros(3)
        off[: len(offset)] = offset
        t = self.task(obj)
        return self.replace_task(obj, target=tuple(np.asarray(t.target) + off))

    def swap_targets(self, a: str, b: str) -> Plan:
        """Exchange the targets (and their yaw and label) of objects ``a`` and ``b``."""
        ta, tb = self.task(a), self.task(b)
        self.replace_task(a, target=tb.target, yaw=tb.yaw, label=tb.label, release=tb.release)
        return self.replace_task(
            b, target=ta.target, yaw=ta.yaw, label=ta.label, release=ta.release
        )

    def remove(self, obj: str) -> Plan:
        """Delete ``obj``'s pick (missed object): it stays where the scene leaves it."""
        del self.tasks[self.index(obj)]
        return self

    def reorder(self, order: Iterable[str]) -> Plan:
        """Execute the tasks in ``order`` (a permutation of :attr:`objects`)."""
        order = list(order)
        if sorted(order) != sorted(self.objects):
            raise SimError(f"Plan.reorder: {order} is not a permutation of {self.objects}")
        by_obj = {t.obj: t for t in self.tasks}
        self.tasks = [by_obj[o] for o in order]
        return self

    def copy(self) -> Plan:
        return dataclasses.replace(self, tasks=list(self.tasks))

    def validate(self, objects: Sequence[str]) -> None:
        """Raise :class:`SimError` if a task names an object the scene does not have."""
        for t in self.tasks:
            if t.obj not in objects:
                raise SimError(
                    f"Plan: task object {t.obj!r} is not one of the scene's objects {list(objects)}"
                )

    def to_json(self) -> dict[str, Any]:
        return {
            "tasks": [t.to_json() for t in self.tasks],
            "home": list(self.home),
            "hover_height": self.hover_height,
            "speed": self.speed,
        }
