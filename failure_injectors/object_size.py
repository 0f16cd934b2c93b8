"""``object_size`` (benign): every task object is scaled for the episode (Colosseum's *object
size* factor), within what the task still accepts.

Each object's geometry is scaled uniformly by its own factor, drawn from ``scale`` (default
0.85-1.15, ±15 %), about its resting contact point (:class:`~failure_injectors.edits.ScaleBodies`):
the object still starts resting on its support with its origin at the scene's resting height,
so the scene's start poses, the plan's grasp heights and the task check's goal height stay
valid. Masses scale with the volume (same density).

*What the task still accepts.* The nominal plan approaches each object with its fingers open to
``open_width``; an object wider than that across the fingers cannot be grasped. A factor's upper
bound is therefore capped per object at ``(open_width - 2 * fit_margin) / width`` (``width``:
the object's extent along its body x, the axis the fingers close along; ``fit_margin``
default 3 mm a side), which caps the plate at about x1.12; no other object reaches its cap.
Grasps stay real: the fingers close until both touch the scaled object, so the recorded finger
opening at each grasp follows the object's scaled width (tests/test_benign_variations.py
checks it). Measured: 20/20 task successes per task over scene seeds 0-19
(``scripts/plot_benign.py --success 20``), and 10/10 per task over seeds 0-9 at either extreme
(``scale`` fixed to 0.85-0.86 or 1.14-1.15).

Unlike the visual variations, this one changes physics (contacts, the grasp pose, the
trajectories): the episode is not compared with the plain nominal episode (its twin is itself);
it must pass the task check, like every benign episode (issue 18 item 5).

Params: ``{"scale": {object: s}, "rest": {object: h}}`` (``h``: the object's origin height above
its support at the start, metres).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sim_tasks._gl import mujoco
from sim_tasks.mjcf import SceneVariation

from .base import BaseInjector, Hooks, Kind, _range
from .edits import ScaleBodies
from .object_color import scalar_option


def body_extent_x(model: Any, body: str) -> float:
    """The extent (metres) of a body's geoms along its own x axis, in a compiled model.

    Each geom's local bounding box (``geom_aabb``) is rotated and moved into the body frame;
    the width is the spread of their corners along x.
    """
    b = model.body(body).id
    xs: list[float] = []
    corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != b:
            continue
        centre, half = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, np.asarray(model.geom_quat[g], float))
        pts = (centre + corners * half) @ mat.reshape(3, 3).T + model.geom_pos[g]  # (8, 3)
        xs.extend(pts[:, 0].tolist())
    return float(max(xs) - min(xs))


class ObjectSize(BaseInjector):
    """Scale the task objects (see module docstring)."""

    name: ClassVar[str] = "object_size"
    kind: ClassVar[Kind] = "benign"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {"scale": (0.85, 1.15), "fit_margin": 0.003}
    changes_physics: ClassVar[bool] = True

    def validate(self) -> None:
        self.config["scale"] = _range("object_size.scale", self.config["scale"], 0.5, 2.0)
        self.config["fit_margin"] = scalar_option(
            "object_size.fit_margin", self.config["fit_margin"], 0.0, 0.05
        )

    def caps(self, scene: Any, plan: Any) -> dict[str, float]:
        """The largest factor per object that still fits the plan's finger opening."""
        opening = {t.obj: float(t.open_width) for t in plan.tasks}
        margin = 2.0 * self.config["fit_margin"]
        return {
            obj: (opening[obj] - margin) / body_extent_x(scene.model, obj)
            for obj in scene.objects
            if obj in opening
        }

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        lo, hi = self.config["scale"]
        caps = self.caps(scene, plan)
        scale, rest = {}, {}
        for obj in scene.objects:
            top = min(hi, caps.get(obj, hi))
            scale[obj] = float(rng.uniform(min(lo, top), top))
            rest[obj] = float(scene.body_pos(obj)[2] - scene.support_height(obj))
        return {"scale": scale, "rest": rest}

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        edit = ScaleBodies(
            tuple((obj, float(s), float(params["rest"][obj])) for obj, s in params["scale"].items())
        )
        return Hooks(variation=SceneVariation(edit=edit))
