"""``distractor`` (benign): an extra body that is not an entity sits in or enters the scene.

Fig. 7 (4): visual clutter that must *not* raise an alarm. The body is a non-colliding mocap
body (:class:`~failure_injectors.edits.MocapBody`), so the entities' physics, actions and
proprio stay bit-identical to the nominal twin (``check`` verifies it) and the labels stay 0;
what changes is the image: its pixels belong to no entity and it can occlude them (mask
perception then sees shrunken or missing masks).

Params: ``{"shape", "size", "rgba", "motion", "start", "end", "t0", "t1", "yaw", "tilt"}``,
three kinds of ``motion`` (option ``motions``):

* ``static``: sits at a free spot of the work surface (table top; floor beside the belt) for
  the whole episode;
* ``enters``: slides in from outside the camera's view to such a spot during [t0, t1] s and
  stays there;
* ``passes``: a long capsule (an arm reaching over) crosses above the workspace during
  [t0, t1] s, above the gripper's path, occluding whatever is under it, and leaves the view.

Sizes 2-6 cm (half-extents); colours random but away from the entities' colours is not
enforced (a distractor looking like an entity is the hard case for a detector).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sim_tasks.mjcf import SceneVariation
from watchdog.errors import ConfigError

from .base import BaseInjector, Hooks, Kind
from .edits import MocapBody

MOTIONS = ("static", "enters", "passes")

# Free spots (xmin, xmax, ymin, ymax) on the work surface, inside the camera's view and away
# from every object's start slot and goal under the ±4 cm workspace shift, with the x or y
# coordinate a distractor enters from (outside the view).
_REGIONS: dict[str, list[tuple[tuple[float, float, float, float], tuple[str, float]]]] = {
    "table_setting": [
        ((-0.32, -0.22, 0.18, 0.30), ("x", -0.65)),  # back left
        ((-0.30, -0.20, -0.30, -0.16), ("x", -0.65)),  # front left
        ((0.24, 0.38, 0.25, 0.31), ("x", 0.70)),  # back right
        ((0.28, 0.38, -0.30, -0.22), ("x", 0.70)),  # front right
    ],
    "conveyor_sorting": [
        ((-0.38, 0.38, -0.32, -0.19), ("y", -0.60)),  # floor in front of the belt
        ((-0.38, 0.38, 0.56, 0.68), ("y", 0.95)),  # floor behind the bins
    ],
}
_SURFACE_Z = {"table_setting": 0.0, "conveyor_sorting": 0.0}
# Heights of a passing body: above the hovering gripper (palm + wrist top), below the camera.
_PASS_Z = {"table_setting": (0.40, 0.52), "conveyor_sorting": (0.52, 0.66)}
_PASS_X = {"table_setting": (-0.60, 0.70), "conveyor_sorting": (-0.65, 0.65)}
_PASS_Y = {"table_setting": (-0.10, 0.25), "conveyor_sorting": (-0.05, 0.30)}
_SHAPE_NAMES = ("box", "cylinder", "sphere", "capsule", "ellipsoid")


def _minjerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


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
        motion = str(self.config["motions"][int(rng.integers(len(self.config["motions"])))])
        lo, hi = self.config["size"]
        rgba = [*rng.uniform(0.05, 0.95, size=3).tolist(), 1.0]
        t0 = float(rng.uniform(0.5, 6.0))
        if motion == "passes":
            r = float(rng.uniform(0.03, 0.05))
            half = float(rng.uniform(0.10, 0.18))
            z = float(rng.uniform(*_PASS_Z[self.task]))
            y0, y1 = (float(v) for v in rng.uniform(*_PASS_Y[self.task], size=2))
            xa, xb = _PASS_X[self.task]
            if rng.uniform() < 0.5:
                xa, xb = xb, xa
            t1 = t0 + float(rng.uniform(2.0, 4.0))
            yaw = math.atan2(y1 - y0, xb - xa)
            return {
                "motion": motion,
                "shape": "capsule",
                "size": [r, half],
                "rgba": rgba,
                "start": [xa, y0, z],
                "end": [xb, y1, z],
                "t0": t0,
                "t1": t1,
                "yaw": yaw,
                "tilt": math.pi / 2,  # lying along its direction of travel, like an arm
            }
        shape = str(_SHAPE_NAMES[int(rng.integers(len(_SHAPE_NAMES)))])
        hxy = float(rng.uniform(lo, hi))
        hz = float(rng.uniform(lo, max(lo, min(hi * 1.5, 0.08))))
        size, zc = self._size(shape, hxy, hz)
        regions = _REGIONS[self.task]
        (x0, x1, y0, y1), (axis, outside) = regions[int(rng.integers(len(regions)))]
        end = [float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)), _SURFACE_Z[self.task] + zc]
        start = list(end)
        if motion == "enters":
            start[0 if axis == "x" else 1] = outside
        t1 = t0 + float(rng.uniform(1.0, 2.5)) if motion == "enters" else t0
        return {
            "motion": motion,
            "shape": shape,
            "size": size,
            "rgba": rgba,
            "start": start,
            "end": end,
            "t0": t0,
            "t1": t1,
            "yaw": float(rng.uniform(-math.pi, math.pi)),
            "tilt": 0.0,
        }

    @staticmethod
    def _size(shape: str, hxy: float, hz: float) -> tuple[list[float], float]:
        """MuJoCo size and the centre height of a body resting on the surface."""
        if shape == "box" or shape == "ellipsoid":
            return [hxy, hxy * 0.8, hz], hz
        if shape == "cylinder":
            return [hxy, hz], hz
        if shape == "sphere":
            return [hxy], hxy
        return [hxy * 0.6, hz], hz + hxy * 0.6  # capsule standing up

    def body(self, params: Mapping[str, Any]) -> MocapBody:
        return MocapBody(
            name="benign",
            shape=params["shape"],
            size=tuple(float(v) for v in params["size"]),
            rgba=tuple(float(v) for v in params["rgba"]),  # type: ignore[arg-type]
            pos=tuple(float(v) for v in params["start"]),  # type: ignore[arg-type]
            yaw=float(params["yaw"]),
            tilt=float(params["tilt"]),
        )

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        body = self.body(params)
        variation = SceneVariation(edit=body)
        if params["motion"] == "static":
            return Hooks(variation=variation)
        start, end = np.asarray(params["start"]), np.asarray(params["end"])
        t0, t1 = float(params["t0"]), float(params["t1"])
        cache: dict[int, int] = {}

        def move(step: int, ctx: Any) -> None:
            key = id(ctx.model)
            if key not in cache:
                cache.clear()
                cache[key] = int(ctx.model.body(body.body_name).mocapid[0])
            t = (step + 1) * ctx.scene.control_dt  # the pose the next physics step shows
            s = _minjerk((t - t0) / (t1 - t0))
            ctx.data.mocap_pos[cache[key]] = start + s * (end - start)

        return Hooks(variation=variation, step_callbacks=(move,))
