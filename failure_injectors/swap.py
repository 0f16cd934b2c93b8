"""``swap``: two objects' targets are exchanged (object inversion, Fig. 7 (2)).

* ``table_setting``: fork and knife change sides (the fork ends right of the plate, the knife
  left), each placed with the other's target yaw.
* ``conveyor_sorting``: the two items go into each other's bins.

Params: ``{"pair": [a, b]}``. The pair is fixed per task (option ``pair``), so the rng is not
used; resampling a swap can only help through a new scene seed.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError

from .base import BaseInjector, Hooks, Kind, breakdown


class Swap(BaseInjector):
    """Exchange the targets of two objects (see module docstring)."""

    name: ClassVar[str] = "swap"
    kind: ClassVar[Kind] = "failure"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {
        "pair": {"table_setting": ("fork", "knife"), "conveyor_sorting": ("plastic", "can")},
    }

    def validate(self) -> None:
        pair = tuple(str(o) for o in self.config["pair"])
        if len(pair) != 2 or pair[0] == pair[1]:
            raise ConfigError(f"{self.name}.pair: expected two different objects, got {pair!r}")
        self.config["pair"] = pair

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        a, b = self.config["pair"]
        for o in (a, b):
            plan.index(o)  # raises a one-line SimError for an object the plan lacks
        return {"pair": [a, b]}

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        a, b = params["pair"]
        return Hooks(plan_hook=lambda plan, scene: plan.swap_targets(a, b))

    def affected(self, params: Mapping[str, Any]) -> list[str]:
        """Both objects of the pair (each ends at the other's target)."""
        return [str(o) for o in params["pair"]]

    def check(self, episode: Episode, params: Mapping[str, Any]) -> str | None:
        b = breakdown(episode)
        wrong = [o for o in params["pair"] if not b[o]]
        if len(wrong) < 2:
            return f"{self.name}: only {wrong} ended at a wrong place"
        bins = episode.meta["outcome"].get("bins")
        if bins is not None:
            a, c = params["pair"]
            goal = episode.meta["outcome"]["goal_bins"]
            if bins[a] != goal[c] or bins[c] != goal[a]:
                return f"{self.name}: items did not end in each other's bins ({bins})"
        return None
