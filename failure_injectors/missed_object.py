"""``missed_object``: the controller skips one object's pick (Fig. 7 (6)).

A plan edit (``plan.remove``). The object stays where the scene put it; in ``conveyor_sorting``
the item rides past the pick region to the belt's end stop. The departure from nominal is the
moment the controller would have started that object's pick and goes for the next one (or home).

Params: ``{"obj"}``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from watchdog.core.episode import Episode

from .base import BaseInjector, Hooks, Kind, breakdown, pick


class MissedObject(BaseInjector):
    """Remove one object's pick from the plan (see module docstring)."""

    name: ClassVar[str] = "missed_object"
    kind: ClassVar[Kind] = "failure"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {"objects": None}

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        return {"obj": pick(rng, self.config["objects"] or plan.objects)}

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        obj = params["obj"]
        return Hooks(plan_hook=lambda plan, scene: plan.remove(obj))

    def affected(self, params: Mapping[str, Any]) -> list[str]:
        """The skipped object (the later objects are only picked earlier, not wrongly)."""
        return [str(params["obj"])]

    def check(self, episode: Episode, params: Mapping[str, Any]) -> str | None:
        obj = params["obj"]
        if breakdown(episode)[obj]:
            return f"{self.name}: {obj} reached its goal without a pick"
        return None
