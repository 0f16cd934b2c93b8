"""MJCF from parts, and the model-building hook (:class:`SceneVariation`).

Scenes assemble their XML from small string builders (header, camera, gripper, objects), compile
it through :class:`mujoco.MjSpec`, and let a :class:`SceneVariation` edit the spec before
compilation. A variation is the hook for benign changes that must not touch scene code:

* ``distractors``: extra bodies that are *not* entities (Fig. 7 (4)). They are static and appended
  after every other body, so they add no degrees of freedom and, unless their geoms touch an
  entity, the entities' physics is bit-identical with and without them. They do occlude, and
  their pixels belong to no entity's mask.
* ``camera_shift``: moves the scene's fixed cameras (metres, world frame) while each keeps looking
  at its point; wrist cameras ride on the robot and are left alone.
* ``light_scale`` / ``light_shift``: scale every light's diffuse colour and move the lights.
* ``edit``: any further ``callable(spec)`` applied last, for one-off changes.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._gl import mujoco
from .errors import SimError

Vec3 = tuple[float, float, float]

GRIPPER_FINGER_GAP = 0.003  # inner face offset from the palm axis at joint value 0, metres
GRIPPER_MAX_STROKE = 0.075  # per-finger slide range, metres
GRIPPER_REACH = 0.082  # palm centre to fingertip bottom, metres


def f(values: ArrayLike) -> str:
    """Format numbers for MJCF attributes."""
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 0:
        return f"{float(arr):.6g}"
    return " ".join(f"{v:.6g}" for v in arr.ravel())


def look_at_quat(eye: ArrayLike, target: ArrayLike) -> np.ndarray:
    """(4,) wxyz quaternion of a MuJoCo camera at ``eye`` looking at ``target``, image up ~ +z.

    MuJoCo cameras look along their local -z with +y up in the image.
    """
    eye_a, tgt = np.asarray(eye, float), np.asarray(target, float)
    back = eye_a - tgt
    back /= np.linalg.norm(back)
    up = np.array([0.0, 0.0, 1.0])
    if abs(back @ up) > 0.999:  # looking straight down: choose +y as the image's up
        up = np.array([0.0, 1.0, 0.0])
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    cam_up = np.cross(back, right)
    mat = np.stack([right, cam_up, back], axis=1)  # columns = camera axes in world
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    return quat


def header(model_name: str, *, timestep: float, offsize: int = 640) -> str:
    """<mujoco> opening, options and visual settings tuned for fast offscreen rendering."""
    return f"""<mujoco model="{model_name}">
  <compiler angle="radian" autolimits="true"/>
  <size nuser_cam="3"/>
  <option timestep="{f(timestep)}" integrator="implicitfast" cone="elliptic" impratio="2"/>
  <visual>
    <global offwidth="{offsize}" offheight="{offsize}"/>
    <quality shadowsize="1024" offsamples="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <map znear="0.02" zfar="20"/>
  </visual>
  <default>
    <geom solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <default class="visual"><geom contype="0" conaffinity="0" group="1"/></default>
  </default>
"""


def camera(name: str, eye: ArrayLike, target: ArrayLike, fovy: float) -> str:
    """A fixed camera looking at ``target``; the target is kept in ``user`` for re-aiming."""
    return (
        f'<camera name="{name}" pos="{f(eye)}" quat="{f(look_at_quat(eye, target))}" '
        f'fovy="{f(fovy)}" user="{f(target)}"/>'
    )


def gripper_body(home: ArrayLike) -> str:
    """The mocap target and the free-floating two-finger parallel gripper (entity ``gripper``).

    Fetch pattern: a ``mocap`` body welded to a free ``hand`` body. The hand has gravity
    compensation so the weld only has to follow the commanded pose. Fingers are slide joints along
    the hand's x axis, coupled by a joint equality and driven by one position actuator; joint
    damping keeps them stable. The palm is narrower than the full stroke (so it does not sweep
    neighbouring objects); each finger hangs from a carriage that slides along it. All gripper
    geoms are visible and occlude objects. The hand carries a ``wrist`` camera behind the palm,
    looking down past the fingers (a view, issue 18 item 4; cameras change no physics).
    """
    g, r = GRIPPER_FINGER_GAP, GRIPPER_MAX_STROKE
    return f"""
    <body name="gripper_mocap" mocap="true" pos="{f(home)}"/>
    <body name="hand" pos="{f(home)}" gravcomp="1">
      <freejoint name="hand_free"/>
      <geom name="palm" type="box" size="0.05 0.022 0.012" rgba="0.3 0.3 0.34 1" mass="0.3"/>
      <geom name="wrist" type="cylinder" size="0.02 0.06" pos="0 0 0.072" rgba="0.62 0.63 0.66 1" mass="0.1"/>
      <camera name="wrist" pos="0 -0.05 0.02" euler="0.35 0 0" fovy="80"/>
      <body name="finger_left" gravcomp="1">
        <joint name="finger_left" type="slide" axis="-1 0 0" range="0 {f(r)}" damping="20" armature="0.01"/>
        <geom name="finger_left" type="box" size="0.006 0.013 0.035" pos="{f([-(g + 0.006), 0, -0.047])}"
              rgba="0.85 0.15 0.1 1" mass="0.03" friction="1.5 0.02 0.001"/>
        <geom name="carriage_left" class="visual" type="box" size="0.01 0.016 0.0125" pos="{f([-(g + 0.01), 0, 0])}" rgba="0.4 0.4 0.44 1"/>
      </body>
      <body name="finger_right" gravcomp="1">
        <joint name="finger_right" type="slide" axis="1 0 0" range="0 {f(r)}" damping="20" armature="0.01"/>
        <geom name="finger_right" type="box" size="0.006 0.013 0.035" pos="{f([g + 0.006, 0, -0.047])}"
              rgba="0.85 0.15 0.1 1" mass="0.03" friction="1.5 0.02 0.001"/>
        <geom name="carriage_right" class="visual" type="box" size="0.01 0.016 0.0125" pos="{f([g + 0.01, 0, 0])}" rgba="0.4 0.4 0.44 1"/>
      </body>
    </body>"""


def gripper_constraints(objects: Sequence[str]) -> str:
    """Equalities (mocap weld, finger coupling, one inactive grasp weld per object) and actuator."""
    welds = "\n".join(
        f'    <weld name="grasp_{o}" body1="hand" body2="{o}" active="false" solref="0.01 1"/>'
        for o in objects
    )
    return f"""  <equality>
    <weld name="mocap_weld" body1="gripper_mocap" body2="hand" solref="0.02 1" solimp="0.9 0.95 0.001"/>
    <joint name="finger_coupling" joint1="finger_left" joint2="finger_right"/>
{welds}
  </equality>
  <actuator>
    <position name="fingers" joint="finger_left" kp="400" ctrlrange="0 {f(GRIPPER_MAX_STROKE)}" forcerange="-15 15"/>
  </actuator>
"""


# ---------------------------------------------------------------------------------- variation
GEOM_SHAPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
}


def geom_type(shape: str, owner: str) -> Any:
    """The ``mjtGeom`` of a shape name; an unknown one raises a one-line SimError."""
    if shape not in GEOM_SHAPES:
        raise SimError(f"{owner}: shape {shape!r} is not one of {sorted(GEOM_SHAPES)}")
    return GEOM_SHAPES[shape]


@dataclasses.dataclass(frozen=True)
class Distractor:
    """A static extra body that is not an entity (benign visual clutter).

    Attributes:
        name: Body name (prefixed ``distractor_`` in the model).
        shape: ``box``, ``cylinder``, ``sphere``, ``capsule`` or ``ellipsoid``.
        size: MuJoCo geom size (half-sizes), metres.
        pos: (3,) world position, metres.
        rgba: Colour.
        yaw: Rotation about world z, radians.
        collide: Whether the geom has contacts. Static geoms never collide with the table or
            other static geoms; keep it away from the gripper's path or set False to be sure it
            cannot change the entities' physics.
    """

    name: str
    shape: str = "box"
    size: tuple[float, ...] = (0.04, 0.04, 0.04)
    pos: Vec3 = (0.0, 0.0, 0.04)
    rgba: tuple[float, float, float, float] = (0.2, 0.6, 0.2, 1.0)
    yaw: float = 0.0
    collide: bool = True

    def __post_init__(self) -> None:
        geom_type(self.shape, f"Distractor {self.name!r}")
        vals = [*self.size, *self.pos, *self.rgba, self.yaw]
        if not all(math.isfinite(float(v)) for v in vals) or min(self.size) <= 0:
            raise SimError(f"Distractor {self.name!r}: size/pos/rgba must be finite and size > 0")


@dataclasses.dataclass(frozen=True)
class SceneVariation:
    """Benign model changes applied to the MjSpec before compilation (see module docstring).

    Frozen and hashable, so rollouts can cache one compiled scene per variation.
    """

    distractors: tuple[Distractor, ...] = ()
    camera_shift: Vec3 = (0.0, 0.0, 0.0)
    light_scale: float = 1.0
    light_shift: Vec3 = (0.0, 0.0, 0.0)
    edit: Callable[[Any], None] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "distractors", tuple(self.distractors))
        for name, v in (("camera_shift", self.camera_shift), ("light_shift", self.light_shift)):
            if len(v) != 3 or not all(math.isfinite(float(x)) for x in v):
                raise SimError(f"SceneVariation: {name} must be 3 finite numbers, got {v!r}")
        if not (math.isfinite(self.light_scale) and self.light_scale >= 0):
            raise SimError(f"SceneVariation: light_scale must be >= 0, got {self.light_scale!r}")

    @property
    def is_identity(self) -> bool:
        return self == SceneVariation()

    def names(self) -> tuple[str, ...]:
        """Short tags of what this variation changes, for ``Episode.benign``."""
        tags = []
        if self.distractors:
            tags.append("distractor")
        if any(self.camera_shift):
            tags.append("camera_shift")
        if self.light_scale != 1.0 or any(self.light_shift):
            tags.append("lighting")
        if self.edit is not None:
            tags.append("model_edit")
        return tuple(tags)

    def to_json(self) -> dict[str, Any]:
        return {
            "distractors": [dataclasses.asdict(d) for d in self.distractors],
            "camera_shift": list(self.camera_shift),
            "light_scale": self.light_scale,
            "light_shift": list(self.light_shift),
            "edit": None if self.edit is None else getattr(self.edit, "__name__", repr(self.edit)),
        }

    def apply(self, spec: Any) -> None:
        """Edit ``spec`` (a :class:`mujoco.MjSpec`) in place."""
        if any(self.camera_shift):
            # the scene's fixed cameras only (``main``, ``front``): a wrist camera rides on its
            # arm, and its pose is in the arm link's frame (issue 18 item 4)
            for cam in spec.worldbody.cameras:
                target = np.asarray(cam.userdata, float)
                cam.pos = np.asarray(cam.pos) + np.asarray(self.camera_shift)
                if target.size == 3:  # re-aim at the scene's look-at point
                    cam.quat = look_at_quat(cam.pos, target)
        for light in spec.lights:
            light.diffuse = np.clip(np.asarray(light.diffuse) * self.light_scale, 0.0, 1.0)
            light.pos = np.asarray(light.pos) + np.asarray(self.light_shift)
        for d in self.distractors:
            half = d.yaw / 2
            body = spec.worldbody.add_body(
                name=f"distractor_{d.name}",
                pos=list(d.pos),
                quat=[math.cos(half), 0, 0, math.sin(half)],
            )
            size = list(d.size) + [0.0] * (3 - len(d.size))
            body.add_geom(
                name=f"distractor_{d.name}",
                type=GEOM_SHAPES[d.shape],
                size=size[:3],
                rgba=list(d.rgba),
                contype=1 if d.collide else 0,
                conaffinity=1 if d.collide else 0,
            )
        if self.edit is not None:
            self.edit(spec)


def compile_model(
    xml: str,
    variation: SceneVariation | None,
    prepare: Callable[[Any], None] | None = None,
) -> Any:
    """Parse ``xml``, call ``prepare(spec)``, apply ``variation``, compile.

    ``prepare`` is where an embodiment attaches its robot (before the variation, so distractors
    stay the last bodies). Errors become one-line :class:`SimError`.
    """
    try:
        spec = mujoco.MjSpec.from_string(xml)
    except Exception as exc:
        raise SimError(f"scene MJCF does not parse: {str(exc).splitlines()[0]}") from None
    if prepare is not None:
        prepare(spec)
    if variation is not None:
        variation.apply(spec)
    try:
        return spec.compile()
    except Exception as exc:
        raise SimError(f"scene model does not compile: {str(exc).splitlines()[0]}") from None


@dataclasses.dataclass(frozen=True)
class EditChain:
    """Apply several edits in order."""

    edits: tuple[Any, ...]

    def __call__(self, spec: Any) -> None:
        for e in self.edits:
            e(spec)


def merge_variations(parts: Sequence[SceneVariation | None]) -> SceneVariation | None:
    """One variation doing everything ``parts`` do (shifts add, light scales multiply)."""
    given = [p for p in parts if p is not None]
    if not given:
        return None
    if len(given) == 1:
        return given[0]
    edits: list[Any] = []
    for p in given:
        if isinstance(p.edit, EditChain):
            edits.extend(p.edit.edits)
        elif p.edit is not None:
            edits.append(p.edit)
    scale = 1.0
    for p in given:
        scale *= p.light_scale
    return SceneVariation(
        distractors=tuple(d for p in given for d in p.distractors),
        camera_shift=tuple(np.sum([p.camera_shift for p in given], axis=0).tolist()),  # type: ignore[arg-type]
        light_scale=scale,
        light_shift=tuple(np.sum([p.light_shift for p in given], axis=0).tolist()),  # type: ignore[arg-type]
        edit=EditChain(tuple(edits)) if len(edits) > 1 else (edits[0] if edits else None),
    )
