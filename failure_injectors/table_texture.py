"""``table_texture`` (benign): the work surface gets a new colour and texture for the episode.

Colosseum's *table colour* and *table texture* factors. The surface the objects are picked
from (the table top; on the conveyor, the belt) gets a new material with a MuJoCo builtin 2-D
texture, no image files (:class:`~failure_injectors.edits.Retexture`): ``checker`` (two shades
of one colour), ``gradient`` (between two colours) or ``grid`` (tiles with dark joints), drawn
uniformly from option ``textures``, repeated 2-8 times (``repeat``). Its colour is drawn in HSV
(saturation 0.2-0.9, value 0.3-0.85); the surface's trim (the table's edge, the belt's frame)
takes a darker shade of it. Physics is untouched (the belt keeps its surface velocity): the
ground truth is bit-identical to the nominal twin's, only the pixels change.

Params: ``{"texture", "rgb1": [r, g, b], "rgb2": [r, g, b], "repeat"}``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sim_tasks.mjcf import SceneVariation
from watchdog.core.errors import ConfigError

from .base import BaseInjector, Hooks, Kind, _range, pick
from .edits import TEXTURES, Retexture
from .object_color import hsv_color

# The work surface (retextured) and its trim (recoloured) per task.
SURFACES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "table_setting": (("table_top",), ("table_edge",)),
    "conveyor_sorting": (("belt",), ("belt_frame",)),
}
TRIM_SHADE = 0.7


def check_textures(name: str, value: Any) -> tuple[str, ...]:
    """Validate a ``textures`` option: a non-empty subset of :data:`TEXTURES`."""
    textures = (value,) if isinstance(value, str) else tuple(value)
    bad = [t for t in textures if t not in TEXTURES]
    if not textures or bad:
        raise ConfigError(f"{name}: {bad or 'empty'}; choose from {list(TEXTURES)}")
    return textures


def sample_texture(rng: np.random.Generator, config: Mapping[str, Any]) -> dict[str, Any]:
    """Draw a builtin texture and its two colours from ``config`` (``textures``,
    ``saturation``, ``value``, ``repeat``)."""
    texture = pick(rng, config["textures"])
    rgb1 = hsv_color(rng, config["saturation"], config["value"])
    if texture == "gradient":
        rgb2 = hsv_color(rng, config["saturation"], config["value"])
    elif texture == "checker":
        rgb2 = rgb1 * float(rng.uniform(0.55, 0.8))
    else:  # grid: dark joints
        rgb2 = rgb1 * float(rng.uniform(0.2, 0.4))
    return {
        "texture": texture,
        "rgb1": rgb1.tolist(),
        "rgb2": rgb2.tolist(),
        "repeat": float(rng.uniform(*config["repeat"])),
    }


def validate_texture_options(name: str, config: dict[str, Any]) -> None:
    """Check the texture options of ``table_texture`` / ``background`` in place."""
    config["textures"] = check_textures(f"{name}.textures", config["textures"])
    for key in ("saturation", "value"):
        config[key] = _range(f"{name}.{key}", config[key], 0.0, 1.0)
    config["repeat"] = _range(f"{name}.repeat", config["repeat"], 0.5, 64.0)


def _rgb(values: Any) -> tuple[float, float, float]:
    r, g, b = (float(v) for v in values)
    return r, g, b


def retexture(tag: str, params: Mapping[str, Any], geoms: tuple[str, ...], trim: Any) -> Retexture:
    """The edit realising sampled texture ``params`` on ``geoms`` (``trim``: plain recolours)."""
    return Retexture(
        tag=tag,
        geoms=geoms,
        builtin=str(params["texture"]),
        rgb1=_rgb(params["rgb1"]),
        rgb2=_rgb(params["rgb2"]),
        repeat=float(params["repeat"]),
        trim=tuple(trim),
    )


class TableTexture(BaseInjector):
    """Recolour and retexture the work surface (see module docstring)."""

    name: ClassVar[str] = "table_texture"
    kind: ClassVar[Kind] = "benign"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {
        "textures": TEXTURES,
        "saturation": (0.2, 0.9),
        "value": (0.3, 0.85),
        "repeat": (2.0, 8.0),
    }

    def validate(self) -> None:
        validate_texture_options(self.name, self.config)

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        return sample_texture(rng, self.config)

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        surface, trim = SURFACES[self.task]
        shade = tuple(float(v) * TRIM_SHADE for v in params["rgb1"])
        edit = retexture("surface", params, surface, [(g, shade) for g in trim])
        return Hooks(variation=SceneVariation(edit=edit))
