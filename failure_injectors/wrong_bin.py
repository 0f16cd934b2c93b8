"""``wrong_bin`` (``conveyor_sorting``): an identity sorting error (Fig. 7 (5)).

One item is sorted into the other bin (``plan.set_target`` with the other bin's drop point);
the other item is sorted correctly. Params: ``{"obj", "bin"}`` (the wrong bin).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from watchdog.core.episode import Episode

from .base import BaseInjector, Hooks, Kind, pick


class WrongBin(BaseInjector):
    """Send one item to the other bin (see module docstring)."""

    name: ClassVar[str] = "wrong_bin"
    kind: ClassVar[Kind] = "failure"
    tasks: ClassVar[tuple[str, ...]] = ("conveyor_sorting",)
    options: ClassVar[Mapping[str, Any]] = {"objects": None}

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        obj = pick(rng, self.config["objects"] or plan.objects)
        own = plan.task(obj).label.split(":", 1)[1]
        wrong = next(b for b in sorted(scene.bins) if b != own)
        return {"obj": obj, "bin": wrong, "target": list(scene.bins[wrong])}

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        obj, b, target = params["obj"], params["bin"], tuple(params["target"])
        return Hooks(plan_hook=lambda plan, scene: plan.set_target(obj, target, label=f"bin:{b}"))

    def affected(self, params: Mapping[str, Any]) -> list[str]:
        """The item sent to the wrong bin."""
        return [str(params["obj"])]

    def check(self, episode: Episode, params: Mapping[str, Any]) -> str | None:
        obj = params["obj"]
        landed = episode.meta["outcome"]["bins"][obj]
        if landed != params["bin"]:
            return f"{self.name}: {obj} landed in {landed}, not in {params['bin']}"
        return None
