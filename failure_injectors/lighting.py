"""``lighting`` (benign): a change of lighting for the episode.

The key light gets dimmer (x0.45-0.7) or brighter (x1.3-1.7), moves by 20-50 cm horizontally
(shadows and highlights move when shadows are rendered), and its colour is tinted (each channel
x0.85-1.15); the headlight (ambient + diffuse) is scaled by 0.6-1.4. Physics is untouched.

Params: ``{"scale", "shift": [dx, dy, 0], "tint": [r, g, b], "headlight"}``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sim_tasks.mjcf import SceneVariation

from .base import BaseInjector, Hooks, Kind, _range
from .edits import LightTint


class Lighting(BaseInjector):
    """Change the lights (see module docstring)."""

    name: ClassVar[str] = "lighting"
    kind: ClassVar[Kind] = "benign"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {
        "dim": (0.45, 0.7),
        "bright": (1.3, 1.7),
        "shift": (0.2, 0.5),
        "tint": (0.85, 1.15),
        "headlight": (0.6, 1.4),
    }

    def validate(self) -> None:
        for key, hi in (
            ("dim", 1.0),
            ("bright", 5.0),
            ("shift", 2.0),
            ("tint", 2.0),
            ("headlight", 3.0),
        ):
            self.config[key] = _range(f"lighting.{key}", self.config[key], 0.0, hi)

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        which = "dim" if rng.uniform() < 0.5 else "bright"
        scale = float(rng.uniform(*self.config[which]))
        ang = float(rng.uniform(-math.pi, math.pi))
        d = float(rng.uniform(*self.config["shift"]))
        lo, hi = self.config["tint"]
        tint = rng.uniform(lo, hi, size=3)
        return {
            "scale": scale,
            "shift": [d * math.cos(ang), d * math.sin(ang), 0.0],
            "tint": tint.tolist(),
            "headlight": float(rng.uniform(*self.config["headlight"])),
        }

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        return Hooks(
            variation=SceneVariation(
                light_scale=float(params["scale"]),
                light_shift=tuple(float(v) for v in params["shift"]),  # type: ignore[arg-type]
                edit=LightTint(
                    tuple(float(v) for v in params["tint"]),  # type: ignore[arg-type]
                    float(params["headlight"]),
                ),
            )
        )
