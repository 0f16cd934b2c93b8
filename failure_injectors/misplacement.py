"""``misplacement``: one object is placed with a wrong offset from its target (Fig. 7 (1)).

The offset is *relative to the target* (a plan edit, ``plan.offset_target``), so the object
still lands next to where it belongs: with the nominal workspace shift (±4 cm) the absolute
position alone cannot tell it apart from nominal episodes (paper Fig. 3); the relation to the
other objects can.

Params: ``{"obj", "offset": [dx, dy] (m), "magnitude" (m), "angle" (rad)}``.

* ``table_setting``: magnitude uniform in ``magnitude`` (default 4-10 cm, beyond the 2.5 cm
  success tolerance), direction uniform; a direction is redrawn (from the same rng) while the
  new footprint would overlap another object's goal or an object still waiting at its start,
  or leave the table, so the failure is a clean misplacement and not a collision.
* ``conveyor_sorting``: the item is dropped *beside* its bin instead of into it (onto the
  floor): offset 15-22 cm (``magnitude``), either behind the bin (+y) or on its outer side
  (away from the other bin), never into the other bin (that would be ``wrong_bin``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from watchdog.core.episode import Episode

from .base import BaseInjector, Hooks, Kind, _range, breakdown, pick

# Half-extents (x, y) of the objects' footprints at target yaw 0, metres (from the MJCF).
TABLE_FOOTPRINT = {
    "plate": (0.06, 0.06),
    "fork": (0.012, 0.07),
    "knife": (0.009, 0.07),
    "glass": (0.03, 0.03),
}
TABLE_HALF = (0.42, 0.30)  # keep targets this far inside the table's centre, metres
_GAP = 0.01  # required gap between footprints, metres
_MAX_DRAWS = 200


class Misplacement(BaseInjector):
    """Offset one object's target (see module docstring)."""

    name: ClassVar[str] = "misplacement"
    kind: ClassVar[Kind] = "failure"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {
        "magnitude": {"table_setting": (0.04, 0.10), "conveyor_sorting": (0.15, 0.22)},
        "objects": None,  # None: any object of the plan
    }

    def validate(self) -> None:
        self.config["magnitude"] = _range(
            f"{self.name}.magnitude", self.config["magnitude"], 0.0, 0.5
        )

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        objs = self.config["objects"] or plan.objects
        obj = pick(rng, objs)
        lo, hi = self.config["magnitude"]
        if self.task == "conveyor_sorting":
            return self._sample_sorting(rng, scene, plan, obj, lo, hi)
        return self._sample_table(rng, scene, plan, obj, lo, hi)

    def _sample_table(
        self, rng: np.random.Generator, scene: Any, plan: Any, obj: str, lo: float, hi: float
    ) -> dict[str, Any]:
        goals = scene.params["goal"]
        starts = scene.params["start"]
        later = plan.objects[plan.index(obj) + 1 :]  # still at their starts when obj is placed
        obstacles = [(goals[o][:2], TABLE_FOOTPRINT[o]) for o in plan.objects if o != obj]
        # a start footprint is conservative: objects there have any yaw up to ±40°
        obstacles += [(starts[o][:2], (0.07, 0.07)) for o in later]
        target = np.asarray(plan.task(obj).target[:2])
        hx, hy = TABLE_FOOTPRINT[obj]
        for _ in range(_MAX_DRAWS):
            mag = float(rng.uniform(lo, hi))
            ang = float(rng.uniform(-math.pi, math.pi))
            off = mag * np.array([math.cos(ang), math.sin(ang)])
            x, y = target + off
            if abs(x) + hx > TABLE_HALF[0] or abs(y) + hy > TABLE_HALF[1]:
                continue
            clear = all(
                abs(x - ox) >= hx + ex + _GAP or abs(y - oy) >= hy + ey + _GAP
                for (ox, oy), (ex, ey) in obstacles
            )
            if clear:
                return {"obj": obj, "offset": off.tolist(), "magnitude": mag, "angle": ang}
        # a crowded layout: keep the last draw; check() rejects it if it did not misplace
        return {"obj": obj, "offset": off.tolist(), "magnitude": mag, "angle": ang}

    def _sample_sorting(
        self, rng: np.random.Generator, scene: Any, plan: Any, obj: str, lo: float, hi: float
    ) -> dict[str, Any]:
        label = plan.task(obj).label  # "bin:<name>"
        own = label.split(":", 1)[1]
        other = next(b for b in scene.bins if b != own)
        side = "behind" if rng.uniform() < 0.5 else "outside"
        mag = float(rng.uniform(lo, hi))
        if side == "behind":
            off = [0.0, mag]
        else:  # away from the other bin along x
            sign = 1.0 if scene.bins[own][0] > scene.bins[other][0] else -1.0
            off = [sign * mag, 0.0]
        return {"obj": obj, "offset": off, "magnitude": mag, "side": side, "bin": own}

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        obj, off = params["obj"], tuple(params["offset"])
        return Hooks(plan_hook=lambda plan, scene: plan.offset_target(obj, off))

    def affected(self, params: Mapping[str, Any]) -> list[str]:
        """The misplaced object."""
        return [str(params["obj"])]

    def check(self, episode: Episode, params: Mapping[str, Any]) -> str | None:
        obj = params["obj"]
        if breakdown(episode)[obj]:
            return f"{self.name}: {obj} still ended within tolerance of its goal"
        bins = episode.meta["outcome"].get("bins")
        if bins is not None and bins.get(obj) is not None:  # landed in a bin after all
            return f"{self.name}: {obj} landed in {bins[obj]}, not beside its bin"
        return None
