"""Scene B, ``conveyor_sorting``: sort a plastic bottle and a metal can off a moving belt.

A ``surfacevel`` conveyor belt (MuJoCo >= 3.11: the static belt geom's surface moves, so objects
ride on it without any moving bodies) carries the two items along +x. The gripper waits above
each item's pick region, picks it from the moving belt (the descent tracks the item), and drops
it into its own bin: plastic -> yellow ``plastic_bin``, can -> blue ``metal_bin``. Items that are
not picked ride on to an end stop at the downstream end, which keeps them on the belt and in view.

Nominal variability, all drawn in :meth:`ConveyorSorting.sample`: which item comes first, their
start positions along the belt (hence arrival times), lateral positions, the bottle's yaw, the
belt speed (0.06-0.10 m/s) and the gripper's speed factor (±20 %).

Under the stress distribution (:class:`~sim_tasks.scene.SceneStress`, issue #19 item 5) the
drawn belt speed is multiplied by ``belt_speed`` (written into the model's ``geom_surfacevel``
and recorded in the params, so the arrival times, the scripted controller's tracking and
ALOHA's arm choice, which read the items' velocity or the model, follow it), and ``layout = s``
widens the lateral spread to ±5s cm (capped at ±7.5 cm: the can then still clears the rails)
and lets the first item spawn up to 4 (s - 1) cm closer to the pick region (it arrives
sooner; the second item's range, behind it, keeps its 11 cm gap).

World frame: floor at z = 0, belt top at z = 0.08, belt along x, bins at +y.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from . import mjcf
from .embodiments.base import Embodiment
from .mjcf import SceneVariation
from .plan import PickPlace, Plan
from .scene import Scene

BELT_TOP = 0.08
BELT_HALF = (0.42, 0.11)  # belt half-length (x) and half-width (y), metres
_REST_Z = {"plastic": BELT_TOP + 0.024, "can": BELT_TOP + 0.045}
BINS = {"plastic_bin": (-0.10, 0.29), "metal_bin": (0.17, 0.29)}
_BIN_INNER = (0.09, 0.07)  # inner half-sizes, metres
_BIN_HEIGHT = 0.10
_BIN_OF = {"plastic": "plastic_bin", "can": "metal_bin"}
_GRASP = {"plastic": (0.075, 0.006), "can": (0.09, 0.025)}  # opening, fingertip height over belt
_DROP_Z = 0.2  # object centre height at release above a bin
_PICK_REGION = (-0.16, BELT_HALF[0], -BELT_HALF[1], BELT_HALF[1])
_LATERAL = 0.05  # m, half-width of the items' lateral spread (times the stress layout factor)
_LATERAL_MAX = 0.075  # m: a can (radius 3 cm) then clears the rails at 11 cm
_HOME = (0.03, 0.12, 0.30)
_HOVER = 0.30


def _bin(name: str, x: float, y: float, rgba: str) -> str:
    ix, iy = _BIN_INNER
    t, h = 0.006, _BIN_HEIGHT / 2
    return f"""
    <body name="{name}" pos="{x} {y} 0">
      <geom type="box" size="{ix + t} {iy + t} 0.004" pos="0 0 0.004" rgba="{rgba}"/>
      <geom type="box" size="{t} {iy + t} {h}" pos="{-(ix + t)} 0 {h}" rgba="{rgba}"/>
      <geom type="box" size="{t} {iy + t} {h}" pos="{ix + t} 0 {h}" rgba="{rgba}"/>
      <geom type="box" size="{ix} {t} {h}" pos="0 {-(iy + t)} {h}" rgba="{rgba}"/>
      <geom type="box" size="{ix} {t} {h}" pos="0 {iy + t} {h}" rgba="{rgba}"/>
    </body>"""


class ConveyorSorting(Scene):
    """Waste sorting from a conveyor belt into two bins (see module docstring)."""

    name: ClassVar[str] = "conveyor_sorting"
    entity_names: tuple[str, ...] = ("plastic", "can", "gripper")
    class_names: ClassVar[tuple[str, ...]] = ("plastic", "metal", "gripper")
    entity_classes: tuple[int, ...] = (0, 1, 2)
    default_embodiment: ClassVar[str] = "so101"  # the paper's robot (Table 7)
    default_fps: ClassVar[float] = 30.0
    round_objects: ClassVar[frozenset[str]] = frozenset({"can"})
    settle_s: ClassVar[float] = 0.6
    max_duration_s: ClassVar[float] = 30.0
    stress_factors: ClassVar[tuple[str, ...]] = ("layout", "belt_speed")

    camera_eye: ClassVar[tuple[float, float, float]] = (0.0, -0.22, 1.25)
    camera_target: ClassVar[tuple[float, float, float]] = (0.0, 0.12, 0.05)
    camera_fovy: ClassVar[float] = 45.0
    # the paper's one top-down view (Table 7): ``main`` is it, ``top`` names it in multi-view
    # recordings (issue 18 item 4)
    view_aliases: ClassVar[dict[str, str]] = {"top": "main"}

    bins: ClassVar[dict[str, tuple[float, float, float]]] = {
        k: (x, y, _DROP_Z) for k, (x, y) in BINS.items()
    }  # drop targets (object centre at release) per bin

    def mjcf(self) -> str:
        lx, ly = BELT_HALF
        objects = f"""
    <body name="plastic" pos="-0.3 0 {_REST_Z["plastic"]}">
      <freejoint/>
      <geom name="bottle_body" type="capsule" size="0.024 0.045" zaxis="0 1 0" rgba="0.55 0.88 0.65 0.9" mass="0.05" condim="6" friction="1 0.01 0.03"/>
      <geom name="bottle_neck" type="cylinder" size="0.011 0.012" zaxis="0 1 0" pos="0 0.074 0" rgba="0.55 0.88 0.65 0.9" mass="0.005"/>
      <geom name="bottle_cap" type="cylinder" size="0.013 0.007" zaxis="0 1 0" pos="0 0.09 0" rgba="0.1 0.3 0.9 1" mass="0.003"/>
    </body>
    <body name="can" pos="-0.15 0 {_REST_Z["can"]}">
      <freejoint/>
      <geom name="can" type="cylinder" size="0.03 0.045" rgba="0.85 0.1 0.12 1" mass="0.08"/>
      <geom class="visual" type="cylinder" size="0.027 0.0455" rgba="0.8 0.8 0.82 1"/>
      <geom class="visual" type="cylinder" size="0.0302 0.012" rgba="0.95 0.95 0.95 1"/>
    </body>"""
        return (
            mjcf.header(self.name, timestep=self.timestep)
            + f"""  <asset>
    <texture name="floor" type="2d" builtin="checker" width="128" height="128" rgb1="0.42 0.42 0.44" rgb2="0.38 0.38 0.4"/>
    <material name="floor" texture="floor" texrepeat="8 8"/>
    <texture name="belt" type="2d" builtin="checker" width="64" height="64" rgb1="0.12 0.12 0.13" rgb2="0.16 0.16 0.17"/>
    <material name="belt" texture="belt" texrepeat="24 6"/>
  </asset>
  <worldbody>
    <light name="key" pos="0.1 -0.3 1.6" dir="0 0.2 -1" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1" castshadow="true"/>
    {mjcf.camera(self.camera_name, self.camera_eye, self.camera_target, self.camera_fovy)}
    <geom name="floor" type="plane" size="1.2 1.0 0.1" material="floor"/>
    <geom name="belt_frame" class="visual" type="box" pos="0 0 {(BELT_TOP - 0.01) / 2}" size="{lx + 0.02} {ly + 0.015} {(BELT_TOP - 0.01) / 2}" rgba="0.55 0.57 0.6 1"/>
    <geom name="belt" type="box" pos="0 0 {BELT_TOP - 0.005}" size="{lx} {ly} 0.005" material="belt" surfacevel="0.08 0 0 0 0 0" friction="1.2 0.01 0.001"/>
    <geom name="roller_in" class="visual" type="cylinder" pos="{-lx} 0 {BELT_TOP - 0.012}" zaxis="0 1 0" size="0.012 {ly}" rgba="0.3 0.3 0.32 1"/>
    <geom name="roller_out" class="visual" type="cylinder" pos="{lx} 0 {BELT_TOP - 0.012}" zaxis="0 1 0" size="0.012 {ly}" rgba="0.3 0.3 0.32 1"/>
    <geom name="rail_near" type="box" pos="0 {-(ly + 0.005)} {BELT_TOP + 0.01}" size="{lx} 0.005 0.012" rgba="0.7 0.72 0.75 1"/>
    <geom name="rail_far" type="box" pos="0 {ly + 0.005} {BELT_TOP + 0.01}" size="{lx} 0.005 0.012" rgba="0.7 0.72 0.75 1"/>
    <geom name="end_stop" type="box" pos="{lx + 0.005} 0 {BELT_TOP + 0.02}" size="0.005 {ly + 0.01} 0.022" rgba="0.9 0.5 0.1 1"/>
    {_bin("plastic_bin", *BINS["plastic_bin"], "0.95 0.8 0.12 1")}
    {_bin("metal_bin", *BINS["metal_bin"], "0.15 0.35 0.8 1")}
{self.robot_xml(_HOME)}
{objects}
  </worldbody>
{self.robot_model_xml()}</mujoco>
"""
        )

    def __init__(
        self, variation: SceneVariation | None = None, embodiment: str | Embodiment = "gripper"
    ) -> None:
        super().__init__(variation, embodiment)
        self._belt = self.model.geom("belt").id

    # ----------------------------------------------------------------- episode
    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        # nominal (no stress): s = 1 and a belt factor of 1 give the nominal bounds exactly,
        # so the nominal draws (the pinned episode digests) are unchanged
        s, belt = (
            (1.0, 1.0) if self.stress is None else (self.stress.layout, self.stress.belt_speed)
        )
        belt_speed = float(rng.uniform(0.06, 0.10)) * belt
        first = ["plastic", "can"][int(rng.integers(2))]
        second = "can" if first == "plastic" else "plastic"
        x_first = float(rng.uniform(-0.27, -0.19 + 0.04 * (s - 1.0)))
        x_second = float(rng.uniform(-0.39, x_first - 0.11))
        half = min(_LATERAL * s, _LATERAL_MAX)
        lateral = rng.uniform(-half, half, size=2)
        bottle_yaw = float(np.pi / 2 + rng.uniform(-0.15, 0.15))
        can_yaw = float(rng.uniform(-np.pi, np.pi))
        speed = float(rng.uniform(0.8, 1.2))
        x = {first: x_first, second: x_second}
        yaw = {"plastic": bottle_yaw, "can": can_yaw}
        starts = {
            obj: [x[obj], float(lateral[i]), _REST_Z[obj], yaw[obj]]
            for i, obj in enumerate(self.objects)
        }
        arrival = {obj: (_PICK_REGION[0] - x[obj]) / belt_speed for obj in self.objects}
        return {
            "belt_speed": belt_speed,
            "start": starts,  # obj -> [x, y, z, yaw]
            "arrival_s": arrival,  # time each item reaches the pick region at belt speed
            "order": [first, second],
            "speed": speed,
        }

    def apply(self, params: dict[str, Any]) -> None:
        self.model.geom_surfacevel[self._belt] = (params["belt_speed"], 0, 0, 0, 0, 0)
        for obj, (x, y, z, yaw) in params["start"].items():
            self.set_free_pose(obj, (x, y, z), yaw)
        self.set_gripper_home(_HOME)

    def nominal_plan(self) -> Plan:
        tasks = []
        for obj in self.params["order"]:
            width, clearance = _GRASP[obj]
            b = _BIN_OF[obj]
            tasks.append(
                PickPlace(
                    obj,
                    self.bins[b],
                    release="drop",
                    label=f"bin:{b}",
                    pick_region=_PICK_REGION,
                    open_width=width,
                    clearance=clearance,
                )
            )
        return Plan(tasks, home=_HOME, hover_height=_HOVER, speed=self.params["speed"])

    def support_height(self, obj: str) -> float:
        return BELT_TOP

    def in_bin(self, obj: str) -> str | None:
        """The bin an object lies in (inside its walls, not held; it may rest on another item)."""
        if self.gripper.holding == obj:
            return None
        p = self.body_pos(obj)
        for name, (bx, by) in BINS.items():
            inside = abs(p[0] - bx) < _BIN_INNER[0] and abs(p[1] - by) < _BIN_INNER[1]
            if inside and p[2] < _BIN_HEIGHT + 0.05:
                return name
        return None

    def success_breakdown(self) -> dict[str, bool]:
        """Each item lies in its own bin."""
        return {obj: self.in_bin(obj) == _BIN_OF[obj] for obj in self.objects}
