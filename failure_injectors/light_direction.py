"""``light_direction`` (benign): the key light comes from another direction, in another colour.

Colosseum's *light colour* factor, plus the light's direction. Distinct from ``lighting``
(which dims or brightens every light by x0.45-1.7, shifts it 20-50 cm and tints it by ±15 %
per channel): here the brightness on the work surface is kept and what changes is where the
light comes from and its colour.

* Direction: the key light (the scene's first light) swings about the point it shines at
  (:class:`~failure_injectors.edits.OrbitLight`): to a random azimuth (option ``azimuth``,
  default any) and 10-30° lower (``tilt``), at the same distance, so its spot still covers the
  workspace while shading and (when rendered) shadows move. Its diffuse colour is scaled by
  ``sin(old elevation) / sin(new elevation)``, which keeps the irradiance on the work surface
  (Lambert: it goes with the sine of the elevation); channels are clipped at 1.
* Colour: a warm or cool cast along the colour-temperature axis, ``(1 + w, 1, 1 - w)`` with
  ``|w|`` in 0.15-0.4 (``warmth``), normalised to unit luminance (Rec. 709 weights).

Physics is untouched: the ground truth is bit-identical to the nominal twin's.

Params: ``{"light", "azimuth", "tilt", "color": [r, g, b], "gain", "aim_z"}`` (radians; ``gain``
the irradiance-keeping factor).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sim_tasks.mjcf import SceneVariation
from watchdog.core.errors import ConfigError

from .base import BaseInjector, Hooks, Kind, _range
from .edits import OrbitLight, orbit_light

LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 luminance weights


def warm_cool(w: float) -> np.ndarray:
    """(3,) RGB multiplier of a warm (w > 0) or cool (w < 0) cast with unit luminance."""
    rgb = np.array([1.0 + w, 1.0, 1.0 - w])
    return rgb / float(LUMA @ rgb)


class LightDirection(BaseInjector):
    """Swing and colour the key light (see module docstring)."""

    name: ClassVar[str] = "light_direction"
    kind: ClassVar[Kind] = "benign"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {
        "azimuth": (-math.pi, math.pi),
        "tilt": (math.radians(10.0), math.radians(30.0)),
        "warmth": (0.15, 0.4),
    }

    def validate(self) -> None:
        self.config["azimuth"] = _range(
            "light_direction.azimuth", self.config["azimuth"], -math.pi, math.pi
        )
        self.config["tilt"] = _range("light_direction.tilt", self.config["tilt"], 0.0, 1.2)
        self.config["warmth"] = _range("light_direction.warmth", self.config["warmth"], 0.0, 0.6)

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        m = scene.model
        if m.nlight == 0:
            raise ConfigError(f"light_direction: the {self.task} scene has no light to turn")
        light = m.light(0).name
        aim_z = float(scene.support_height(scene.objects[0]))
        azimuth = float(rng.uniform(*self.config["azimuth"]))
        tilt = float(rng.uniform(*self.config["tilt"]))
        w = float(rng.uniform(*self.config["warmth"])) * (1.0 if rng.uniform() < 0.5 else -1.0)
        # compiled model: the light's pose as the scene built it (lights hang off the world body)
        pos, d = np.asarray(m.light_pos[0], float), np.asarray(m.light_dir[0], float)
        _, new = orbit_light(pos, d, azimuth, -tilt, aim_z)
        gain = float(-d[2] / np.linalg.norm(d)) / float(-new[2])  # sin(old el) / sin(new el)
        return {
            "light": light,
            "azimuth": azimuth,
            "tilt": tilt,
            "color": (warm_cool(w) * gain).tolist(),
            "gain": float(gain),
            "aim_z": aim_z,
        }

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        r, g, b = (float(v) for v in params["color"])
        edit = OrbitLight(
            light=str(params["light"]),
            azimuth=float(params["azimuth"]),
            elevation=-float(params["tilt"]),
            color=(r, g, b),
            aim_z=float(params["aim_z"]),
        )
        return Hooks(variation=SceneVariation(edit=edit))
