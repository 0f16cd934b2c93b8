"""``order_violation`` (``table_setting``): the objects are placed in the wrong order.

The task requires the order plate, fork, knife, glass (paper C.1: "predefined spatial
configurations and correct temporal order"). The injector moves one later task ``j`` before an
earlier task ``i`` (``plan.reorder``); the first ``i`` tasks run as in the nominal episode, so
the departure (the onset) comes when the controller heads for the wrong object.

The final arrangement can be correct: the scene's final-state check (``scene.success()``) then
holds, but the task check the generator applies (:func:`sim_tasks.outcome.outcome`) also
requires the pick order, and fails.

Params: ``{"order": [...], "moved", "before", "index"}``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from watchdog.core.episode import Episode

from .base import BaseInjector, Hooks, Kind


class OrderViolation(BaseInjector):
    """Execute one object's task too early (see module docstring)."""

    name: ClassVar[str] = "order_violation"
    kind: ClassVar[Kind] = "failure"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting",)

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        order = list(plan.objects)
        n = len(order)
        i = int(rng.integers(0, n - 1))  # first task done out of order
        j = int(rng.integers(i + 1, n))  # the task that jumps the queue
        moved, before = order[j], order[i]
        new = order[:i] + [moved] + [o for o in order[i:] if o != moved]
        return {"order": new, "moved": moved, "before": before, "index": i}

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        order = list(params["order"])
        return Hooks(plan_hook=lambda plan, scene: plan.reorder(order))

    def affected(self, params: Mapping[str, Any]) -> list[str]:
        """``[moved, before]``: the object picked too early and the one it jumped.

        At the onset the controller heads for ``moved`` when the nominal plan heads for
        ``before``: those two are the first to depart from the nominal twin. Objects between
        them in the nominal order (when ``moved`` jumps more than one place) are also picked
        later, but only as a knock-on of the same single reordering, so they are not counted;
        two entities keep the mode comparable with ``swap`` under top-2 localisation.
        """
        return [str(params["moved"]), str(params["before"])]

    def check(self, episode: Episode, params: Mapping[str, Any]) -> str | None:
        out = episode.meta["outcome"]
        if out["picked"] != list(params["order"]):
            return f"{self.name}: picked {out['picked']}, planned {params['order']}"
        if out["order_ok"]:
            return f"{self.name}: the pick order {out['picked']} is still valid"
        return None
