"""``drop``: a grasp failure; the object is released mid-carry and falls (Fig. 7 (3)).

A step callback waits until the chosen object is held in the sampled phase (``lift`` or
``carry``) and a sampled fraction of that phase's planned duration has passed, then calls
``controller.drop()``: the grasp weld turns off and the fingers open, and the object falls. The scripted controller does not notice and
carries on with its plan (it lowers and releases nothing at the target, then does the next
task), like an open-loop script.

Params: ``{"obj", "phase", "fraction"}``. Option ``windows``: (phase, lo, hi) choices, one
drawn uniformly, then ``fraction`` uniform in [lo, hi]. Defaults: ``table_setting`` carry
0.15-0.85; ``conveyor_sorting`` late in the lift (0.4-0.95) or early in the carry (0-0.3): a
later drop keeps the item's momentum towards the bin and it mostly lands inside it anyway. A
drop can still land in place (above its target, inside the right bin); ``check`` rejects such
episodes and the generator resamples.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError

from .base import BaseInjector, Hooks, Kind, _range, breakdown, pick

EVENT = "injected_drop"


class Drop(BaseInjector):
    """Release the carried object partway through its carry (see module docstring)."""

    name: ClassVar[str] = "drop"
    kind: ClassVar[Kind] = "failure"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {
        "windows": {
            "table_setting": (("carry", 0.15, 0.85),),
            "conveyor_sorting": (("lift", 0.4, 0.95), ("carry", 0.0, 0.3)),
        },
        "objects": None,
    }

    def validate(self) -> None:
        windows = []
        for w in self.config["windows"]:
            try:
                phase, lo, hi = w
            except (TypeError, ValueError):
                raise ConfigError(
                    f"drop.windows: expected (phase, lo, hi) items, got {w!r}"
                ) from None
            if phase not in ("lift", "carry"):
                raise ConfigError(f"drop.windows: phase {phase!r} must be 'lift' or 'carry'")
            windows.append((str(phase), *_range("drop.windows", (lo, hi), 0.0, 1.0)))
        if not windows:
            raise ConfigError("drop.windows: empty")
        self.config["windows"] = tuple(windows)

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        obj = pick(rng, self.config["objects"] or plan.objects)
        windows = self.config["windows"]
        phase, lo, hi = windows[int(rng.integers(len(windows)))]
        return {"obj": obj, "phase": phase, "fraction": float(rng.uniform(lo, hi))}

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        obj, phase, frac = params["obj"], params["phase"], float(params["fraction"])
        fired: list[int] = []

        def drop(step: int, ctx: Any) -> None:
            if fired:
                return
            ph = ctx.phase
            if ph.name != phase or ph.carrying != obj:
                return
            due = ph.step + round(frac * ctx.controller.phase_duration / ctx.scene.control_dt)
            if step >= due and ctx.controller.drop() == obj:
                fired.append(step)
                ctx.mark(EVENT, obj=obj, phase=phase, fraction=frac)

        return Hooks(step_callbacks=(drop,))

    def affected(self, params: Mapping[str, Any]) -> list[str]:
        """The carried object that is released."""
        return [str(params["obj"])]

    def check(self, episode: Episode, params: Mapping[str, Any]) -> str | None:
        obj = params["obj"]
        if not any(e["event"] == EVENT for e in episode.meta["events"]):
            return f"{self.name}: {obj} was never carried, so never dropped"
        if breakdown(episode)[obj]:
            return f"{self.name}: {obj} landed in place"
        return None
