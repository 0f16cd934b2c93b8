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
from sim_tasks.errors import SimError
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


# ------------------------------------------------------------------ issue 18 item 5 edits
# Domain randomisation as named benign variations (Colosseum's factors). Each edit is a frozen
# dataclass of plain tuples, so the SceneVariation holding it stays hashable and compares by
# value; each raises a one-line SimError when the spec lacks what it edits.


def _body(spec: Any, name: str) -> Any:
    body = spec.body(name)
    if body is None:
        raise SimError(f"benign edit: the scene has no body {name!r}")
    return body


def _geom(spec: Any, name: str) -> Any:
    geom = spec.geom(name)
    if geom is None:
        raise SimError(f"benign edit: the scene has no geom {name!r}")
    return geom


@dataclasses.dataclass(frozen=True)
class BodyColors:
    """Recolour every geom of some bodies (``object_color``).

    Attributes:
        colors: ``(body, (r, g, b))`` pairs. Each body's colliding geoms take the colour; its
            decorative (non-colliding) geoms a darker shade of it, so rims and labels stay
            visible. Alpha is kept (the glass stays translucent).
    """

    colors: tuple[tuple[str, tuple[float, float, float]], ...]

    def __call__(self, spec: Any) -> None:
        for name, rgb in self.colors:
            for geom in _body(spec, name).geoms:
                shade = 1.0 if geom.contype or geom.conaffinity else DECOR_SHADE
                geom.rgba = [*np.clip(np.asarray(rgb) * shade, 0.0, 1.0), geom.rgba[3]]


DECOR_SHADE = 0.7  # decorative geoms of a recoloured body: this fraction of its colour


@dataclasses.dataclass(frozen=True)
class ScaleBodies:
    """Scale bodies' geometry uniformly about their resting contact point (``object_size``).

    A body resting with its origin ``h`` above its support has its lowest point at
    ``(0, 0, -h)`` in its frame; each geom's size and position are scaled by ``s`` about that
    point (position ``p -> s p + (s - 1) h z``), so the scaled body still rests with its origin
    at the scene's resting height: the scene's start poses and its task check (goal height)
    stay valid. Masses scale by ``s**3`` (same density; geoms without an explicit mass get it
    from their density anyway).

    Attributes:
        scales: ``(body, s, h)`` triples: body name, scale factor, origin height above support.
    """

    scales: tuple[tuple[str, float, float], ...]

    def __call__(self, spec: Any) -> None:
        for name, s, h in self.scales:
            for geom in _body(spec, name).geoms:
                geom.size = np.asarray(geom.size) * s
                geom.pos = np.asarray(geom.pos) * s + np.array([0.0, 0.0, (s - 1.0) * h])
                if math.isfinite(geom.mass):
                    geom.mass = geom.mass * s**3
                ft = np.asarray(geom.fromto)
                if np.isfinite(ft).all():  # a fromto geom is placed by its end points
                    geom.fromto = ft * s + np.tile([0.0, 0.0, (s - 1.0) * h], 2)


@dataclasses.dataclass(frozen=True)
class Retexture:
    """Give some geoms a new material with a MuJoCo builtin 2-D texture (no image files).

    Used by ``table_texture`` (the work surface) and ``background`` (the floor). The geoms'
    own ``rgba`` is reset to MuJoCo's default so the material shows (a non-default geom rgba
    overrides its material's).

    Attributes:
        tag: Names the new texture and material (``benign_<tag>``).
        geoms: The geoms to retexture.
        builtin: ``checker``, ``gradient`` or ``grid`` (a flat colour with edge marks: tiles).
        rgb1, rgb2: The texture's two colours (grid: tile colour, line colour).
        repeat: Texture repeats across each geom (``texrepeat``, both axes).
        trim: ``(geom, (r, g, b))`` pairs recoloured plainly (e.g. the table's edge).
    """

    tag: str
    geoms: tuple[str, ...]
    builtin: str
    rgb1: tuple[float, float, float]
    rgb2: tuple[float, float, float]
    repeat: float = 4.0
    trim: tuple[tuple[str, tuple[float, float, float]], ...] = ()

    def __post_init__(self) -> None:
        if self.builtin not in TEXTURES:
            raise SimError(f"Retexture {self.tag!r}: builtin {self.builtin!r} not in {TEXTURES}")

    def __call__(self, spec: Any) -> None:
        name = f"benign_{self.tag}"
        grid = self.builtin == "grid"
        tex = spec.add_texture(
            name=name,
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=_BUILTINS[self.builtin],
            width=128,
            height=128,
            rgb1=list(self.rgb1),
            rgb2=list(self.rgb1 if grid else self.rgb2),
        )
        if grid:
            tex.mark = mujoco.mjtMark.mjMARK_EDGE
            tex.markrgb = list(self.rgb2)
        mat = spec.add_material(name=name, texrepeat=[self.repeat, self.repeat])
        mat.textures[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)] = name
        for g in self.geoms:
            geom = _geom(spec, g)
            geom.material = name
            geom.rgba = list(_DEFAULT_RGBA)
        for g, rgb in self.trim:
            geom = _geom(spec, g)
            geom.material = ""
            geom.rgba = [*rgb, 1.0]


TEXTURES = ("checker", "gradient", "grid")
_BUILTINS = {
    "checker": mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
    "gradient": mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
    "grid": mujoco.mjtBuiltin.mjBUILTIN_FLAT,
}
_DEFAULT_RGBA = (0.5, 0.5, 0.5, 1.0)  # MuJoCo's default geom rgba: the material decides


@dataclasses.dataclass(frozen=True)
class OrbitLight:
    """Swing one light about the point it shines at, and give it a colour (``light_direction``).

    The light keeps its distance to its aim point (where its axis meets the plane ``z =
    aim_z``): its direction turns by ``azimuth`` about the vertical and its elevation changes by
    ``elevation``, so the spot still covers the workspace and only the angle of incidence
    (shading, shadows when rendered) moves. Its diffuse colour is multiplied by ``color``,
    which callers normalise to unit luminance: the colour changes, the brightness does not.

    Attributes:
        light: The light's name.
        azimuth, elevation: Radians.
        color: (r, g, b) multiplier.
        aim_z: Height of the plane the light is aimed at, metres.
    """

    light: str
    azimuth: float
    elevation: float
    color: tuple[float, float, float]
    aim_z: float = 0.0

    def __call__(self, spec: Any) -> None:
        light = spec.light(self.light)
        if light is None:
            raise SimError(f"benign edit: the scene has no light {self.light!r}")
        pos, d = orbit_light(light.pos, light.dir, self.azimuth, self.elevation, self.aim_z)
        light.pos, light.dir = pos, d
        light.diffuse = np.clip(np.asarray(light.diffuse) * np.asarray(self.color), 0.0, 1.0)


def orbit_light(
    pos: Any, direction: Any, azimuth: float, elevation: float, aim_z: float
) -> tuple[np.ndarray, np.ndarray]:
    """(3,) position and (3,) unit direction of a light swung about its aim point.

    The aim point is where the ray ``pos + t dir`` meets ``z = aim_z``; the light moves on the
    sphere about it (same distance), its elevation angle clipped to [20°, 89°] so it stays
    above the scene.
    """
    p, d = np.asarray(pos, float), np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    if d[2] > -1e-6:
        raise SimError("benign edit: the light does not point down at the scene")
    aim = p + d * (aim_z - p[2]) / d[2]
    back = p - aim  # (3,) from the aim point to the light
    dist = float(np.linalg.norm(back))
    az = math.atan2(back[1], back[0]) + azimuth
    el = math.asin(back[2] / dist) + elevation
    el = min(max(el, math.radians(20.0)), math.radians(89.0))
    back = dist * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return aim + back, -back / dist


@dataclasses.dataclass(frozen=True)
class CameraPose:
    """Place one camera at ``eye`` looking at ``target``, rolled by ``roll`` (``camera_pose``).

    Attributes:
        camera: The camera's name.
        eye, target: (3,) world points, metres.
        roll: Rotation about the viewing axis, radians (the image turns by it).
    """

    camera: str
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    roll: float = 0.0

    def __call__(self, spec: Any) -> None:
        cam = spec.camera(self.camera)
        if cam is None:
            raise SimError(f"benign edit: the scene has no camera {self.camera!r}")
        cam.pos = list(self.eye)
        cam.quat = rolled_look_at(self.eye, self.target, self.roll)
        cam.userdata = list(self.target)  # camera_shift / AimShift re-aim at the new target


def rolled_look_at(eye: Any, target: Any, roll: float) -> np.ndarray:
    """(4,) wxyz quaternion of a camera at ``eye`` looking at ``target``, rolled by ``roll``."""
    q = look_at_quat(eye, target)
    # the camera looks along its local -z: a roll of +r about local +z turns the image by -r
    qr = np.array([math.cos(roll / 2), 0.0, 0.0, math.sin(roll / 2)])
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, q, qr)
    return out
