"""``camera_shift`` (benign): a small translation and rotation of the camera for the episode.

The camera's eye moves by a random 3-D offset (``translation``, default 2-5 cm) and it is
re-aimed at its look-at point plus a random horizontal offset (``aim``, default 1-3 cm: a
rotation of about 1-3°). The scene's physics is untouched; only the pixels move.

Params: ``{"translation": [dx, dy, dz], "aim": [ax, ay, 0]}`` (metres).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sim_tasks.mjcf import SceneVariation

from .base import BaseInjector, Hooks, Kind, _range
from .edits import AimShift


def _direction(rng: np.random.Generator, dim: int) -> np.ndarray:
    v = rng.normal(size=dim)
    return v / max(float(np.linalg.norm(v)), 1e-12)


class CameraShift(BaseInjector):
    """Move and re-aim the camera (see module docstring)."""

    name: ClassVar[str] = "camera_shift"
    kind: ClassVar[Kind] = "benign"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {"translation": (0.02, 0.05), "aim": (0.01, 0.03)}

    def validate(self) -> None:
        self.config["translation"] = _range(
            "camera_shift.translation", self.config["translation"], 0.0, 0.3
        )
        self.config["aim"] = _range("camera_shift.aim", self.config["aim"], 0.0, 0.3)

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        t = float(rng.uniform(*self.config["translation"])) * _direction(rng, 3)
        ang = float(rng.uniform(-math.pi, math.pi))
        a = float(rng.uniform(*self.config["aim"]))
        return {"translation": t.tolist(), "aim": [a * math.cos(ang), a * math.sin(ang), 0.0]}

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        aim = tuple(float(v) for v in params["aim"])
        return Hooks(
            variation=SceneVariation(
                camera_shift=tuple(float(v) for v in params["translation"]),  # type: ignore[arg-type]
                edit=AimShift(aim) if any(aim) else None,  # type: ignore[arg-type]
            )
        )
