"""``object_color`` (benign): every task object gets a new colour for the episode.

Colosseum's *object colour* factor. Each object's colour is drawn in HSV (hue uniform,
saturation 0.35-1, value 0.35-0.95; options ``saturation``, ``value``) until it lies at least
``min_change`` (RGB distance, default 0.25) from the object's own colour, so the variation is
always visible. The object's colliding geoms take the colour, its decorative geoms (the plate's
well, the glass's rim, the can's label) a darker shade of it (x0.7); alpha is kept, so the
glass stays translucent. The gripper keeps its colours. Physics is untouched, so the episode's
ground truth (world and image-plane tracks, actions, proprio) is bit-identical to the nominal
twin's; only the pixels change (a colour-keyed tracker or a visual detector sees it).

Params: ``{"colors": {object: [r, g, b]}}``.
"""

from __future__ import annotations

import colorsys
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sim_tasks.mjcf import SceneVariation
from watchdog.core.errors import ConfigError

from .base import BaseInjector, Hooks, Kind, _range
from .edits import BodyColors

MAX_DRAWS = 100  # colour draws per object before the last one is kept


def scalar_option(name: str, value: Any, lo: float, hi: float) -> float:
    """Validate a one-number option within [lo, hi]; a bad one raises a one-line ConfigError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a number, got {value!r}") from None
    if not lo <= v <= hi:  # also False for NaN
        raise ConfigError(f"{name}: {v} must lie in [{lo}, {hi}]")
    return v


def hsv_color(
    rng: np.random.Generator, saturation: tuple[float, float], value: tuple[float, float]
) -> np.ndarray:
    """(3,) RGB in [0, 1]: uniform hue, saturation and value drawn from the given ranges."""
    h = float(rng.uniform(0.0, 1.0))
    s = float(rng.uniform(*saturation))
    v = float(rng.uniform(*value))
    return np.array(colorsys.hsv_to_rgb(h, s, v))


def body_rgb(model: Any, body: str) -> np.ndarray:
    """(3,) RGB of a body's first colliding geom (its main colour) in a compiled model."""
    b = model.body(body).id
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == b]
    main = [g for g in geoms if model.geom_contype[g] or model.geom_conaffinity[g]] or geoms
    return np.asarray(model.geom_rgba[main[0], :3], float)


class ObjectColor(BaseInjector):
    """Recolour the task objects (see module docstring)."""

    name: ClassVar[str] = "object_color"
    kind: ClassVar[Kind] = "benign"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {
        "saturation": (0.35, 1.0),
        "value": (0.35, 0.95),
        "min_change": 0.25,
    }

    def validate(self) -> None:
        for key in ("saturation", "value"):
            self.config[key] = _range(f"object_color.{key}", self.config[key], 0.0, 1.0)
        self.config["min_change"] = scalar_option(
            "object_color.min_change", self.config["min_change"], 0.0, 1.0
        )

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        colors: dict[str, list[float]] = {}
        for obj in scene.objects:
            own = body_rgb(scene.model, obj)
            for _ in range(MAX_DRAWS):
                rgb = hsv_color(rng, self.config["saturation"], self.config["value"])
                if float(np.linalg.norm(rgb - own)) >= self.config["min_change"]:
                    break
            colors[obj] = [float(v) for v in rgb]
        return {"colors": colors}

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        colors = []
        for obj, rgb in params["colors"].items():
            r, g, b = (float(v) for v in rgb)
            colors.append((str(obj), (r, g, b)))
        edit = BodyColors(tuple(colors))
        return Hooks(variation=SceneVariation(edit=edit))
