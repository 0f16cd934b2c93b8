"""``camera_pose`` (benign): the camera views the scene from another pose for the episode.

Colosseum's *camera pose* factor: a larger, rotational change than ``camera_shift`` (which
moves the eye by 2-5 cm and re-aims it by 1-3 cm, about 1-3°). The camera orbits its look-at
point: its azimuth turns by 8-20° (option ``azimuth``, either sign), its elevation by 3-10°
(``elevation``, either sign), its distance scales by 0.9-1.1 (``distance``), its look-at point
moves by up to 3 cm (``aim``) and it rolls by 2-6° (``roll``, either sign), so the image turns
and the perspective changes (:class:`~failure_injectors.edits.CameraPose`).

*The image must still show the workspace.* A drawn pose is kept only if every point of
interest projects inside the image with a margin (option ``margin``, default 4 % of the image
side): the entities' start positions, every plan target, the corners of every pick region and
the plan's home position, projected through the new pose with the camera's own field of view
(a square image, the recorded default). Up to ``MAX_DRAWS`` poses are drawn; then the draws
shrink towards the nominal pose (halving each change) until one fits; a margin that not even the
nominal view keeps is a ConfigError.

Physics is untouched: world-frame ground truth, actions and proprio are bit-identical to the
nominal twin's; the image-plane tracks (``positions``) differ, as they should.

Params: ``{"eye": [x, y, z], "target": [x, y, z], "roll", "azimuth", "elevation",
"distance", "shrink", "camera"}`` (metres, radians; ``shrink``: how often the draw was halved).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sim_tasks._gl import mujoco
from sim_tasks.mjcf import SceneVariation
from watchdog.core.errors import ConfigError

from .base import BaseInjector, Hooks, Kind, _range
from .edits import CameraPose, rolled_look_at
from .object_color import scalar_option

MAX_DRAWS = 20
MAX_SHRINK = 6


def _signed(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(*lo_hi)) * (1.0 if rng.uniform() < 0.5 else -1.0)


def orbit(
    eye: np.ndarray, target: np.ndarray, azimuth: float, elevation: float, scale: float
) -> np.ndarray:
    """(3,) eye moved on its sphere about ``target``: azimuth and elevation turned, distance
    scaled; the elevation stays in [15°, 85°]."""
    back = eye - target
    dist = float(np.linalg.norm(back)) * scale
    az = math.atan2(back[1], back[0]) + azimuth
    el = math.asin(back[2] / float(np.linalg.norm(back))) + elevation
    el = min(max(el, math.radians(15.0)), math.radians(85.0))
    return target + dist * np.array(
        [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
    )


def in_view(eye: Any, quat: Any, fovy_deg: float, points: np.ndarray, margin: float) -> bool:
    """Whether all (N, 3) ``points`` project inside a square image of a MuJoCo camera at
    ``eye`` with orientation ``quat`` and vertical field of view ``fovy_deg``, ``margin`` (a
    fraction of the side) away from its border."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, float))
    axes = mat.reshape(3, 3)  # columns: camera x (right), y (up), z (backwards) in world
    p = (np.asarray(points, float) - np.asarray(eye, float)) @ axes  # (N, 3) camera frame
    depth = -p[:, 2]
    if (depth <= 1e-6).any():
        return False
    half = math.tan(math.radians(fovy_deg) / 2.0)
    u, v = p[:, 0] / (depth * half), p[:, 1] / (depth * half)  # in [-1, 1] inside the image
    lim = 1.0 - 2.0 * margin
    return bool((np.abs(u) <= lim).all() and (np.abs(v) <= lim).all())


def points_of_interest(scene: Any, plan: Any) -> np.ndarray:
    """(N, 3) points the camera must keep in view: entity starts, targets, pick regions, home."""
    pts = [*scene.observe(), np.asarray(plan.home, float)]
    for t in plan.tasks:
        pts.append(np.asarray(t.target, float))
        if t.pick_region is not None:
            x0, x1, y0, y1 = t.pick_region
            z = scene.support_height(t.obj)
            pts += [np.array([x, y, z]) for x in (x0, x1) for y in (y0, y1)]
    return np.asarray(pts, float)


class CameraPoseInjector(BaseInjector):
    """Orbit, roll and re-aim the camera (see module docstring)."""

    name: ClassVar[str] = "camera_pose"
    kind: ClassVar[Kind] = "benign"
    tasks: ClassVar[tuple[str, ...]] = ("table_setting", "conveyor_sorting")
    options: ClassVar[Mapping[str, Any]] = {
        "azimuth": (math.radians(8.0), math.radians(20.0)),
        "elevation": (math.radians(3.0), math.radians(10.0)),
        "roll": (math.radians(2.0), math.radians(6.0)),
        "distance": (0.9, 1.1),
        "aim": (0.0, 0.03),
        "margin": 0.04,
    }

    def validate(self) -> None:
        for key, hi in (("azimuth", math.pi), ("elevation", 1.2), ("roll", math.pi / 2)):
            self.config[key] = _range(f"camera_pose.{key}", self.config[key], 0.0, hi)
        self.config["distance"] = _range("camera_pose.distance", self.config["distance"], 0.5, 2.0)
        self.config["aim"] = _range("camera_pose.aim", self.config["aim"], 0.0, 0.3)
        self.config["margin"] = scalar_option("camera_pose.margin", self.config["margin"], 0.0, 0.4)

    def _draw(self, rng: np.random.Generator) -> dict[str, float]:
        c = self.config
        ang = float(rng.uniform(-math.pi, math.pi))
        a = float(rng.uniform(*c["aim"]))
        return {
            "azimuth": _signed(rng, c["azimuth"]),
            "elevation": _signed(rng, c["elevation"]),
            "roll": _signed(rng, c["roll"]),
            "distance": float(rng.uniform(*c["distance"])),
            "aim_x": a * math.cos(ang),
            "aim_y": a * math.sin(ang),
        }

    def sample(self, rng: np.random.Generator, scene: Any, plan: Any) -> dict[str, Any]:
        m = scene.model
        cam = m.camera(scene.camera_name)
        eye = np.asarray(m.cam_pos[cam.id], float)  # a fixed camera on the world body
        target0 = np.asarray(m.cam_user[cam.id, :3], float)  # the scene's look-at point
        fovy = float(m.cam_fovy[cam.id])
        pts = points_of_interest(scene, plan)
        draws = [self._draw(rng) for _ in range(MAX_DRAWS)]
        p = self._fitting(eye, target0, draws, fovy, pts)
        return {
            "camera": scene.camera_name,
            "eye": p["eye"].tolist(),
            "target": p["target"].tolist(),
            **{k: float(p[k]) for k in ("roll", "azimuth", "elevation", "distance")},
            "shrink": int(p["shrink"]),
        }

    def _fitting(
        self,
        eye: np.ndarray,
        target0: np.ndarray,
        draws: list[dict[str, float]],
        fovy: float,
        pts: np.ndarray,
    ) -> dict[str, Any]:
        """The first draw whose pose keeps ``pts`` in view, halving every draw's change after
        each pass over them (``shrink`` in the result)."""
        for shrink in range(MAX_SHRINK + 1):
            for d in draws:
                p = _pose(eye, target0, d, 0.5**shrink)
                if in_view(p["eye"], p["quat"], fovy, pts, self.config["margin"]):
                    return {**p, "shrink": shrink}
        raise ConfigError(
            f"camera_pose.margin: {self.config['margin']} is more than the scene's own view "
            f"leaves around its workspace ({self.task})"
        )

    def hooks(self, params: Mapping[str, Any]) -> Hooks:
        ex, ey, ez = (float(v) for v in params["eye"])
        tx, ty, tz = (float(v) for v in params["target"])
        edit = CameraPose(
            camera=str(params["camera"]),
            eye=(ex, ey, ez),
            target=(tx, ty, tz),
            roll=float(params["roll"]),
        )
        return Hooks(variation=SceneVariation(edit=edit))


def _pose(eye: np.ndarray, target0: np.ndarray, d: Mapping[str, float], k: float) -> dict[str, Any]:
    """The camera pose of draw ``d`` with every change scaled by ``k``."""
    target = target0 + k * np.array([d["aim_x"], d["aim_y"], 0.0])
    scale = 1.0 + k * (d["distance"] - 1.0)
    new_eye = orbit(eye, target, k * d["azimuth"], k * d["elevation"], scale)
    roll = k * d["roll"]
    return {
        "eye": new_eye,
        "target": target,
        "quat": rolled_look_at(new_eye, target, roll),
        "roll": roll,
        "azimuth": k * d["azimuth"],
        "elevation": k * d["elevation"],
        "distance": scale,
    }
