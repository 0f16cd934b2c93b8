"""Scene A, ``table_setting``: set a plate, fork, knife and glass on a table (paper C.1, Fig. 7).

The gripper picks each object from a randomised start slot on the right of the table and places
it relative to the plate's place: fork left of the plate, knife right, glass top-right. Task order
is fixed: plate, fork, knife, glass.

Nominal variability, all drawn in :meth:`TableSetting.sample`:

* start poses: the four objects take the four start slots in random order, each jittered by
  ±2 cm; fork and knife are rotated by up to ±40° (the gripper turns to grasp them);
* placement noise: each target moves by N(0, 3 mm), clipped at 8 mm;
* speed: one factor in [0.8, 1.2] divides every phase duration;
* workspace shift: the whole arrangement (start slots and targets) moves by up to ±4 cm in x
  and y, so absolute positions vary while the relations hold.

Under the stress distribution (:class:`~sim_tasks.scene.SceneStress` ``layout = s``, issue #19
item 5) the layout is wider: the jitter is ±2s cm and the shift ±4s cm, and the start slots move
apart from their grid's centre by the jitter's growth (2 (s - 1) cm on each side), so that the
closest two objects are never closer than nominally (a wider jitter alone would let the plate
and the glass touch, and the fingers opening around the plate hit a neighbour).

World frame: table top at z = 0, x to the camera's right, y away from the camera.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from . import mjcf
from .embodiments.base import yaw_of
from .plan import PickPlace, Plan
from .scene import Scene

# Resting heights of the body origins (geometric centres) on the table, metres.
_REST_Z = {"plate": 0.006, "fork": 0.004, "knife": 0.005, "glass": 0.045}
_PLATE_PLACE = np.array([-0.12, 0.02])
# Targets relative to the plate's place (fork left, knife right, glass top-right).
_RELATIVE = {
    "plate": np.array([0.0, 0.0]),
    "fork": np.array([-0.115, 0.0]),
    "knife": np.array([0.115, 0.0]),
    "glass": np.array([0.115, 0.125]),
}
_LABELS = {
    "plate": "plate_place",
    "fork": "left_of_plate",
    "knife": "right_of_plate",
    "glass": "top_right_of_plate",
}
_SLOTS = np.array([[0.17, -0.10], [0.17, 0.10], [0.33, -0.10], [0.33, 0.10]])
_JITTER = 0.02  # m, start-slot jitter (half-width), times the stress layout factor
_SHIFT = 0.04  # m, workspace shift (half-width), times the stress layout factor
_GRASP = {  # total finger opening on approach, fingertip height above the table at the grasp
    "plate": (0.14, 0.0015),
    "fork": (0.042, 0.001),
    "knife": (0.046, 0.001),
    "glass": (0.092, 0.025),
}
_HOME = (0.08, -0.14, 0.24)
_HOVER = 0.2
POS_TOL = 0.025  # m, success tolerance on each object's xy
YAW_TOL = 0.35  # rad, fork and knife must lie along the target direction


def _wider_slots(s: float) -> np.ndarray:
    """(4, 2) start slots moved apart from their grid's centre by the jitter's growth, so the
    minimum distance between two jittered slots stays the nominal one (module docstring)."""
    centre = _SLOTS.mean(axis=0)
    off = _SLOTS - centre
    return centre + off + np.sign(off) * _JITTER * (s - 1.0)


class TableSetting(Scene):
    """Pick-and-place of four table-setting objects (see module docstring)."""

    name: ClassVar[str] = "table_setting"
    entity_names: tuple[str, ...] = ("plate", "fork", "knife", "glass", "gripper")
    class_names: ClassVar[tuple[str, ...]] = ("dish", "utensil", "glass", "gripper")
    entity_classes: tuple[int, ...] = (0, 1, 1, 2, 3)
    default_embodiment: ClassVar[str] = "aloha"  # the paper's robot (Table 7)
    default_fps: ClassVar[float] = 15.0
    round_objects: ClassVar[frozenset[str]] = frozenset({"plate", "glass"})
    settle_s: ClassVar[float] = 0.6
    max_duration_s: ClassVar[float] = 50.0
    stress_factors: ClassVar[tuple[str, ...]] = ("layout",)

    camera_eye: ClassVar[tuple[float, float, float]] = (0.06, -0.38, 0.92)
    camera_target: ClassVar[tuple[float, float, float]] = (0.06, 0.06, 0.0)
    camera_fovy: ClassVar[float] = 48.0
    # Views (issue 18 item 4, the paper's four ALOHA views): ``main`` is the high view over the
    # table from its near edge (ALOHA's ``cam_high``), named ``top`` in multi-view recordings;
    # ``front`` looks across the table from low at the near edge (``cam_low``), towards the
    # arms; ALOHA adds ``left_wrist`` and ``right_wrist``, the mocap gripper its ``wrist``.
    # Extra cameras change neither the physics nor the main camera's pixels
    # (tests/test_multiview.py).
    view_aliases: ClassVar[dict[str, str]] = {"top": "main"}
    front_eye: ClassVar[tuple[float, float, float]] = (0.06, -0.62, 0.28)
    front_target: ClassVar[tuple[float, float, float]] = (0.06, 0.08, 0.02)
    front_fovy: ClassVar[float] = 55.0

    def mjcf(self) -> str:
        objects = f"""
    <body name="plate" pos="0.33 -0.1 {_REST_Z["plate"]}">
      <freejoint/>
      <geom name="plate" type="cylinder" size="0.06 0.006" rgba="0.96 0.96 0.93 1" mass="0.3"/>
      <geom class="visual" type="cylinder" size="0.04 0.0062" rgba="0.86 0.86 0.84 1"/>
    </body>
    <body name="fork" pos="0.17 -0.1 {_REST_Z["fork"]}">
      <freejoint/>
      <geom name="fork_handle" type="box" size="0.0055 0.07 0.004" rgba="0.95 0.68 0.12 1" mass="0.04"/>
      <geom name="fork_head" type="box" size="0.012 0.022 0.004" pos="0 0.048 0" rgba="0.95 0.68 0.12 1" mass="0.01"/>
    </body>
    <body name="knife" pos="0.17 0.1 {_REST_Z["knife"]}">
      <freejoint/>
      <geom name="knife_handle" type="box" size="0.007 0.0375 0.005" pos="0 -0.0325 0" rgba="0.12 0.1 0.1 1" mass="0.03"/>
      <geom name="knife_blade" type="box" size="0.009 0.0375 0.003" pos="0 0.0325 -0.002" rgba="0.78 0.8 0.85 1" mass="0.02"/>
    </body>
    <body name="glass" pos="0.33 0.1 {_REST_Z["glass"]}">
      <freejoint/>
      <geom name="glass" type="cylinder" size="0.03 0.045" rgba="0.45 0.78 0.95 0.85" mass="0.2"/>
      <geom class="visual" type="cylinder" size="0.0305 0.003" pos="0 0 0.043" rgba="0.2 0.5 0.8 1"/>
    </body>"""
        return (
            mjcf.header(self.name, timestep=self.timestep)
            + f"""  <asset>
    <material name="table" rgba="0.62 0.47 0.31 1" specular="0.1" shininess="0.2"/>
  </asset>
  <worldbody>
    <light name="key" pos="0.2 -0.4 1.6" dir="-0.1 0.25 -1" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1" castshadow="true"/>
    {mjcf.camera(self.camera_name, self.camera_eye, self.camera_target, self.camera_fovy)}
    {mjcf.camera("front", self.front_eye, self.front_target, self.front_fovy)}
    <geom name="floor" class="visual" type="plane" pos="0 0 -0.75" size="3 3 0.1" rgba="0.25 0.25 0.28 1"/>
    <geom name="table_top" type="plane" size="0.48 0.36 0.01" material="table"/>
    <geom name="table_edge" class="visual" type="box" pos="0 0 -0.027" size="0.48 0.36 0.025" rgba="0.45 0.32 0.2 1"/>
{self.robot_xml(_HOME)}
{objects}
  </worldbody>
{self.robot_model_xml()}</mujoco>
"""
        )

    @classmethod
    def objects_static(cls) -> tuple[str, ...]:
        return cls.entity_names[:-1]

    # ----------------------------------------------------------------- episode
    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        s = 1.0 if self.stress is None else self.stress.layout
        slots = _SLOTS if s == 1.0 else _wider_slots(s)
        shift = rng.uniform(-_SHIFT * s, _SHIFT * s, size=2)
        order = rng.permutation(4)
        jitter = rng.uniform(-_JITTER * s, _JITTER * s, size=(4, 2))
        yaw = rng.uniform(-np.deg2rad(40), np.deg2rad(40), size=4)
        yaw[[0, 3]] = rng.uniform(-np.pi, np.pi, size=2)  # round objects: any yaw
        noise = np.clip(rng.normal(0.0, 0.003, size=(4, 2)), -0.008, 0.008)
        speed = float(rng.uniform(0.8, 1.2))
        starts, goals = {}, {}
        for i, obj in enumerate(self.objects):
            xy = slots[order[i]] + jitter[i] + shift
            starts[obj] = [float(xy[0]), float(xy[1]), _REST_Z[obj], float(yaw[i])]
            g = _PLATE_PLACE + shift + _RELATIVE[obj] + noise[i]
            goals[obj] = [float(g[0]), float(g[1]), _REST_Z[obj]]
        return {
            "shift": shift.tolist(),
            "start": starts,  # obj -> [x, y, z, yaw]
            "goal": goals,  # obj -> [x, y, z] (target yaw is 0 for every object)
            "speed": speed,
        }

    def apply(self, params: dict[str, Any]) -> None:
        for obj, (x, y, z, yaw) in params["start"].items():
            self.set_free_pose(obj, (x, y, z), yaw)
        self.set_gripper_home(_HOME)

    def nominal_plan(self) -> Plan:
        tasks = []
        for obj in self.objects:
            width, clearance = _GRASP[obj]
            gx, gy, gz = self.params["goal"][obj]
            tasks.append(
                PickPlace(
                    obj,
                    (gx, gy, gz),
                    yaw=None if obj in self.round_objects else 0.0,
                    release="place",
                    label=_LABELS[obj],
                    open_width=width,
                    clearance=clearance,
                )
            )
        return Plan(tasks, home=_HOME, hover_height=_HOVER, speed=self.params["speed"])

    def support_height(self, obj: str) -> float:
        return 0.0

    def success_breakdown(self) -> dict[str, bool]:
        """Object within ``POS_TOL`` of its nominal goal, resting on the table, upright/aligned."""
        out = {}
        for obj in self.objects:
            pos, quat = self.body_pose(obj)
            gx, gy, gz = self.params["goal"][obj]
            ok = bool(np.hypot(pos[0] - gx, pos[1] - gy) < POS_TOL and abs(pos[2] - gz) < 0.01)
            # body z axis must point up (the glass upright, flat objects flat)
            ok &= bool(1.0 - 2.0 * (quat[1] ** 2 + quat[2] ** 2) > 0.95)
            if obj not in self.round_objects:
                dyaw = (yaw_of(quat) + np.pi / 2) % np.pi - np.pi / 2  # 0 or pi both lie along y
                ok &= bool(abs(dyaw) < YAW_TOL)
            out[obj] = ok
        return out
