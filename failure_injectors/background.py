"""``background`` (benign): the floor around the work surface gets a new colour and texture.

Colosseum's *background* factor. The scene's floor (beyond the table; around the conveyor and
its bins) gets a new material with a MuJoCo builtin 2-D texture (``checker``, ``gradient`` or
``grid``, option ``textures``; repeated 2-12 times) in a colour drawn in HSV (saturation
0.1-0.9, value 0.15-0.8). The renderer draws no skybox (``sim_tasks.render``), so the floor is
the whole background the camera sees. Physics is untouched: the ground truth is bit-identical
to the nominal twin's, only the pixels change.

Params: ``{"texture", "rgb1": [r, g, b], "rgb2": [r, g, b], "repeat"}``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sim_tasks.mjcf import SceneVariation

from .base import BaseInjector, Hooks, Kind
from .edits import TEXTURES
from .table_texture import retexture, sample_texture, validate_texture_options

FLOORS: dict[str, tuple[str, ...]] = {
    "table_setting": ("floor",),
    "conveyor_sorting": ("floor",),
}


class Background(BaseInjector):
    """Recolour and retexture the floor (see module docstring)."""

    name: ClassVar[str] = "background"
    kind: ClassVar[Kind] = "benign"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {
        "textures": TEXTURES,
        "saturation": (0.1, 0.9),
        "value": (0.15, 0.8),
        "repeat": (2.0, 12.0),
    }

    def validate(self) -> None:
        validate_texture_options(self.name, self.config)

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        return sample_texture(rng, self.config)

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        edit = retexture("background", params, FLOORS[self.task], ())
        return Hooks(variation=SceneVariation(edit=edit))
