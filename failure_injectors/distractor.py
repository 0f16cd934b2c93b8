"""``distractor`` (benign): an extra body that is not an entity sits in or enters the scene.

Fig. 7 (4): visual clutter that must *not* raise an alarm. The body is a non-colliding mocap
body (:class:`~failure_injectors.edits.MocapBody`), so the entities' physics, actions and
proprio stay bit-identical to the nominal episode (``make_episode`` verifies it) and the labels
stay 0; what changes is the image: its pixels belong to no entity and it can occlude them
(mask perception then sees shrunken or missing masks, the tracker's problem).

Params: ``{"motion", "shape", "size", "rgba", "yaw", "tilt", "path"}`` where ``path`` is a
list of ``[t, x, y, z]`` waypoints (s, m) joined by minimum-jerk segments (before the first
waypoint the body is at the first one, after the last at the last). Three ``motion`` kinds
(option ``motions``, drawn uniformly):

* ``static``: sits at a free spot of the work surface (table top; floor beside the belt, in
  view) for the whole episode;
* ``enters``: slides in from outside the camera's view to such a spot (1-2.5 s) and stays;
* ``reaches``: a long capsule, like an arm, reaches in from outside the view and hovers above
  the gripper's path, on the camera ray through a random object's start or goal (table) or a
  point of the belt's pick area or a bin (sorting), so that it hides that point; it holds
  there 1-3 s and withdraws.

Sizes: 2-6 cm half-extents (option ``size``); reaching capsules 3.5-5 cm radius. Colours are
random, and may resemble an entity's (the hard case for a detector).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sim_tasks.controller import minjerk
from sim_tasks.mjcf import GEOM_SHAPES, SceneVariation
from watchdog.core.errors import ConfigError

from .base import BaseInjector, Hooks, Kind, pick
from .edits import MocapBody

MOTIONS = ("static", "enters", "reaches")

# Free spots (xmin, xmax, ymin, ymax) on the work surface, inside the camera's view and away
# from every object's start slot and goal under the ±4 cm workspace shift, with the axis and
# coordinate (outside the view) a distractor enters from.
_REGIONS: dict[str, list[tuple[tuple[float, float, float, float], tuple[int, float]]]] = {
    "table_setting": [
        ((-0.32, -0.22, 0.18, 0.30), (0, -0.65)),  # back left
        ((-0.30, -0.20, -0.30, -0.16), (0, -0.65)),  # front left
        ((0.24, 0.38, 0.25, 0.31), (0, 0.70)),  # back right
        ((0.28, 0.38, -0.30, -0.22), (0, 0.70)),  # front right
    ],
    "conveyor_sorting": [
        ((-0.38, 0.38, -0.32, -0.19), (1, -0.60)),  # floor in front of the belt
        ((-0.38, 0.38, 0.56, 0.68), (1, 0.95)),  # floor behind the bins
    ],
}
# Heights of a reaching body: above the hovering gripper (palm + wrist top), below the camera.
_REACH_Z = {"table_setting": (0.40, 0.50), "conveyor_sorting": (0.52, 0.62)}
_REACH_FROM_X = {"table_setting": (-0.75, 0.80), "conveyor_sorting": (-0.80, 0.80)}
# When the reach starts, s (the episodes last ~20-30 s and ~9-14 s).
_REACH_T0 = {"table_setting": (1.0, 14.0), "conveyor_sorting": (0.5, 6.0)}


def path_position(path: np.ndarray, t: float) -> np.ndarray:
    """(3,) position at time ``t`` on a (K, 4) ``[t, x, y, z]`` waypoint path."""
    if t <= path[0, 0] or len(path) == 1:
        return path[0, 1:]
    for (ta, *a), (tb, *b) in itertools.pairwise(path):
        if t <= tb:
            s = minjerk((t - ta) / (tb - ta)) if tb > ta else 1.0
            return np.asarray(a) + s * (np.asarray(b) - np.asarray(a))
    return path[-1, 1:]


class DistractorInjector(BaseInjector):
    """Add a non-entity body (see module docstring)."""

    name: ClassVar[str] = "distractor"
    kind: ClassVar[Kind] = "benign"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {"motions": MOTIONS, "size": (0.02, 0.06)}

    def validate(self) -> None:
        motions = tuple(self.config["motions"])
        bad = [m for m in motions if m not in MOTIONS]
        if not motions or bad:
            raise ConfigError(f"distractor.motions: {bad or 'empty'}; choose from {list(MOTIONS)}")
        self.config["motions"] = motions
        lo, hi = (float(v) for v in self.config["size"])
        if not 0.005 <= lo <= hi <= 0.2:
            raise ConfigError(f"distractor.size: ({lo}, {hi}) must lie in [0.005, 0.2] m")
        self.config["size"] = (lo, hi)

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        motions = self.config["motions"]
        motion = pick(rng, motions)
        rgba = [*rng.uniform(0.05, 0.95, size=3).tolist(), 1.0]
        if motion == "reaches":
            return {"motion": motion, "rgba": rgba, **self._reach(rng, scene)}
        lo, hi = self.config["size"]
        shape = pick(rng, tuple(GEOM_SHAPES))
        hxy = float(rng.uniform(lo, hi))
        hz = float(rng.uniform(lo, max(lo, min(hi * 1.5, 0.08))))
        size, zc = self._size(shape, hxy, hz)
        regions = _REGIONS[self.task]
        (x0, x1, y0, y1), (axis, outside) = regions[int(rng.integers(len(regions)))]
        end = [float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)), zc]
        path = [[0.0, *end]]
        if motion == "enters":
            start = list(end)
            start[axis] = outside
            t0 = float(rng.uniform(0.5, 6.0))
            path = [[t0, *start], [t0 + float(rng.uniform(1.0, 2.5)), *end]]
        return {
            "motion": motion,
            "shape": shape,
            "size": size,
            "rgba": rgba,
            "yaw": float(rng.uniform(-math.pi, math.pi)),
            "tilt": 0.0,
            "path": path,
        }

    def _reach(self, rng: np.random.Generator, scene: Any) -> dict[str, Any]:
        """An arm-like capsule reaching over a point of interest and holding there."""
        if self.task == "table_setting":
            points = [v[:2] for v in scene.params["start"].values()]
            points += [v[:2] for v in scene.params["goal"].values()]
        else:
            points = [[float(rng.uniform(-0.16, 0.20)), 0.0], *[b[:2] for b in scene.bins.values()]]
        px, py = (float(v) for v in points[int(rng.integers(len(points)))])
        target = np.array([px + float(rng.normal(0, 0.02)), py + float(rng.normal(0, 0.02)), 0.03])
        z = float(rng.uniform(*_REACH_Z[self.task]))
        # hover on the camera ray through the target, so that it hides the target in the image
        # (straight above it, an elevated body would show further up the image)
        cam = np.asarray(scene.data.cam_xpos[scene.model.camera(scene.camera_name).id])
        s = (cam[2] - z) / (cam[2] - target[2])
        over = (cam[:2] + s * (target[:2] - cam[:2])).tolist()
        side = _REACH_FROM_X[self.task][int(rng.integers(2))]
        start = [side, over[1] + float(rng.uniform(-0.15, 0.15)), z]
        t0 = float(rng.uniform(*_REACH_T0[self.task]))
        t1 = t0 + float(rng.uniform(1.0, 2.0))
        t2 = t1 + float(rng.uniform(1.0, 3.0))
        t3 = t2 + float(rng.uniform(1.0, 2.0))
        half = float(rng.uniform(0.12, 0.20))
        # the capsule lies along the reach, its far end over the point of interest
        yaw = math.atan2(over[1] - start[1], over[0] - start[0])
        back = [over[0] - half * math.cos(yaw), over[1] - half * math.sin(yaw), z]
        return {
            "shape": "capsule",
            "size": [float(rng.uniform(0.035, 0.05)), half],
            "yaw": yaw,
            "tilt": math.pi / 2,
            "path": [[t0, *start], [t1, *back], [t2, *back], [t3, *start]],
        }

    @staticmethod
    def _size(shape: str, hxy: float, hz: float) -> tuple[list[float], float]:
        """MuJoCo size and the centre height of a body resting on the surface (z = 0)."""
        if shape in ("box", "ellipsoid"):
            return [hxy, hxy * 0.8, hz], hz
        if shape == "cylinder":
            return [hxy, hz], hz
        if shape == "sphere":
            return [hxy], hxy
        return [hxy * 0.6, hz], hz + hxy * 0.6  # capsule standing up

    def body(self, params: Mapping[str, Any]) -> MocapBody:
        """The model edit adding the distractor at its first waypoint."""
        return MocapBody(
            name="benign",
            shape=params["shape"],
            size=tuple(float(v) for v in params["size"]),
            rgba=tuple(float(v) for v in params["rgba"]),  # type: ignore[arg-type]
            pos=tuple(float(v) for v in params["path"][0][1:]),  # type: ignore[arg-type]
            yaw=float(params["yaw"]),
            tilt=float(params["tilt"]),
        )

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        body = self.body(params)
        variation = SceneVariation(edit=body)
        path = np.asarray(params["path"], dtype=float)  # (K, 4)
        if len(path) == 1:
            return Hooks(variation=variation)
        cache: dict[int, int] = {}

        def move(step: int, ctx: Any) -> None:
            key = id(ctx.model)
            if key not in cache:
                cache.clear()
                cache[key] = int(ctx.model.body(body.body_name).mocapid[0])
            t = (step + 1) * ctx.scene.control_dt  # the time the coming physics step reaches
            ctx.data.mocap_pos[cache[key]] = path_position(path, t)

        return Hooks(variation=variation, step_callbacks=(move,))
