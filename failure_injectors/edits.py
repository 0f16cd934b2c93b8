"""Model edits for benign variations: hashable ``SceneVariation.edit`` callables.

``SceneVariation`` is frozen and cached per value (``Scene.with_variation``), so an edit must be
hashable and compare by value: each edit here is a frozen dataclass, and :class:`EditChain`
composes several (a variation has one ``edit`` slot).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from sim_tasks._gl import mujoco
from sim_tasks.mjcf import geom_type, look_at_quat


@dataclasses.dataclass(frozen=True)
class MocapBody:
    """A non-colliding mocap body with one geom: a distractor that can move.

    Mocap, so a step callback can move it through ``data.mocap_pos`` (reset by
    ``mj_resetData`` to ``pos`` at every episode start: no state leaks between episodes); no
    contacts (``contype = conaffinity = 0``) and no degrees of freedom, so the entities' physics
    is bit-identical with and without it. It still occludes, and its pixels belong to no entity.

    Attributes:
        name: Body name (``distractor_<name>`` in the model).
        shape: box, cylinder, sphere, capsule or ellipsoid.
        size: MuJoCo geom size (half-sizes), metres.
        rgba: Colour.
        pos: (3,) initial world position, metres.
        yaw: Rotation about world z, radians.
        tilt: Rotation about the body y axis after the yaw, radians: pi/2 lays a capsule's
            axis (body z) flat along the yaw direction.
    """

    name: str
    shape: str
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    pos: tuple[float, float, float]
    yaw: float = 0.0
    tilt: float = 0.0

    def __post_init__(self) -> None:
        geom_type(self.shape, f"MocapBody {self.name!r}")  # fail at construction, not build

    @property
    def body_name(self) -> str:
        return f"distractor_{self.name}"

    def quat(self) -> list[float]:
        qz = np.array([math.cos(self.yaw / 2), 0.0, 0.0, math.sin(self.yaw / 2)])
        qy = np.array([math.cos(self.tilt / 2), 0.0, math.sin(self.tilt / 2), 0.0])
        q = np.zeros(4)
        mujoco.mju_mulQuat(q, qz, qy)
        return q.tolist()

    def __call__(self, spec: Any) -> None:
        body = spec.worldbody.add_body(
            name=self.body_name, pos=list(self.pos), quat=self.quat(), mocap=True
        )
        size = [*self.size, 0.0, 0.0, 0.0][:3]
        body.add_geom(
            name=self.body_name,
            type=geom_type(self.shape, self.body_name),
            size=size,
            rgba=list(self.rgba),
            contype=0,
            conaffinity=0,
        )


@dataclasses.dataclass(frozen=True)
class AimShift:
    """Re-aim every camera at its look-at point plus ``shift`` (a small rotation), metres."""

    shift: tuple[float, float, float]

    def __call__(self, spec: Any) -> None:
        for cam in spec.cameras:
            target = np.asarray(cam.userdata, float)
            if target.size == 3:
                cam.quat = look_at_quat(cam.pos, target + np.asarray(self.shift))


@dataclasses.dataclass(frozen=True)
class LightTint:
    """Multiply every light's diffuse colour by ``tint`` (rgb) and the headlight by ``headlight``."""

    tint: tuple[float, float, float]
    headlight: float

    def __call__(self, spec: Any) -> None:
        for light in spec.lights:
            light.diffuse = np.clip(np.asarray(light.diffuse) * np.asarray(self.tint), 0.0, 1.0)
        hl = spec.visual.headlight
        hl.ambient = np.clip(np.asarray(hl.ambient) * self.headlight, 0.0, 1.0)
        hl.diffuse = np.clip(np.asarray(hl.diffuse) * self.headlight, 0.0, 1.0)
