"""The Scene protocol: build -> reset(rng) -> plan -> step -> observe -> success.

A scene (dm_control composer in spirit, much smaller) owns one compiled MuJoCo model and its data.
Its hooks, in the order a rollout calls them:

1. ``mjcf()`` returns the scene's XML, assembled from parts (:mod:`sim_tasks.mjcf`); the
   constructor compiles it through :class:`mujoco.MjSpec` after applying an optional
   :class:`~sim_tasks.mjcf.SceneVariation` (distractors, camera, lighting, any spec edit).
2. ``reset(rng)`` resets the physics, draws *every* random scene parameter from ``rng`` (and from
   nothing else, so an injector's own rng can never perturb scene sampling) via ``sample(rng)``,
   and writes them into the model and data via ``apply(params)``.
3. ``make_plan()`` returns the nominal, editable :class:`~sim_tasks.plan.Plan`.
4. ``step()`` advances the physics by one control step (``control_substeps`` physics steps).
5. ``observe()`` returns the (C, 3) ground-truth world positions of the entities.
6. ``success()`` / ``success_breakdown()`` judge the final state against the *nominal* goals
   drawn at reset, never against the (possibly edited) plan.

Entities are the objects followed by the gripper, always last and named ``gripper``.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from ._gl import mujoco
from .gripper import Gripper
from .mjcf import SceneVariation, compile_model
from .plan import Plan


class Scene(abc.ABC):
    """Base class of the simulated scenes.

    Class attributes to set in a subclass:
        name: Registry and ``Episode.task`` name.
        entity_names: The C entity names, objects first, ``"gripper"`` last.
        class_names: The scene's coarse class vocabulary.
        entity_classes: (C,) index into ``class_names`` per entity.
        default_fps: Recording rate used when ``rollout(fps=None)``.
        round_objects: Objects whose grasp yaw does not matter.
        camera_name: The MJCF camera that renders the episode.
        timestep: Physics step, seconds.
        control_substeps: Physics steps per control step.
        settle_s: Recording continues this long after the controller is done.
        max_duration_s: Hard cap on an episode's length.

    Args:
        variation: Benign model changes applied before compilation; None for the nominal model.
    """

    name: ClassVar[str]
    entity_names: ClassVar[tuple[str, ...]]
    class_names: ClassVar[tuple[str, ...]]
    entity_classes: ClassVar[tuple[int, ...]]
    default_fps: ClassVar[float]
    round_objects: ClassVar[frozenset[str]] = frozenset()
    camera_name: ClassVar[str] = "main"
    timestep: ClassVar[float] = 1.0 / 240.0
    control_substeps: ClassVar[int] = 4
    settle_s: ClassVar[float] = 0.6
    max_duration_s: ClassVar[float] = 60.0

    def __init__(self, variation: SceneVariation | None = None) -> None:
        self.variation = None if variation is None or variation.is_identity else variation
        self.model = compile_model(self.mjcf(), self.variation)
        self.data = mujoco.MjData(self.model)
        self.objects: tuple[str, ...] = self.entity_names[:-1]
        self.gripper = Gripper(self.model, self.data, self.objects)
        self.entity_bodies = np.array(
            [self.model.body(o).id for o in self.objects] + [self.gripper.hand]
        )  # (C,)
        self._dof = {
            o: int(self.model.jnt_dofadr[self.model.body(o).jntadr[0]]) for o in self.objects
        }
        self._eq_data0 = self.model.eq_data.copy()
        self.params: dict[str, Any] = {}
        self._variants: dict[SceneVariation, Scene] = {}

    # ----------------------------------------------------------------- hooks to implement
    @abc.abstractmethod
    def mjcf(self) -> str:
        """The scene's MJCF XML (before variation)."""

    @abc.abstractmethod
    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        """Draw every random scene parameter from ``rng``; JSON-serialisable values only."""

    @abc.abstractmethod
    def apply(self, params: dict[str, Any]) -> None:
        """Write sampled parameters into ``self.model`` / ``self.data`` (poses, belt speed, ...)."""

    @abc.abstractmethod
    def make_plan(self) -> Plan:
        """The nominal plan for the current episode (call after ``reset``)."""

    @abc.abstractmethod
    def success_breakdown(self) -> dict[str, bool]:
        """Per-object task success in the current state."""

    @abc.abstractmethod
    def support_height(self, obj: str) -> float:
        """World z of the surface an object is picked from (table top, belt)."""

    # ----------------------------------------------------------------- lifecycle
    @property
    def control_dt(self) -> float:
        return self.timestep * self.control_substeps

    def reset(self, rng: np.random.Generator) -> dict[str, Any]:
        """Reset the physics and draw a new episode's parameters from ``rng`` only."""
        mujoco.mj_resetData(self.model, self.data)
        self.model.eq_data[:] = self._eq_data0
        self.gripper.reset()
        self.params = self.sample(rng)
        self.apply(self.params)
        mujoco.mj_forward(self.model, self.data)
        return self.params

    def step(self) -> None:
        """Advance one control step."""
        mujoco.mj_step(self.model, self.data, nstep=self.control_substeps)

    def observe(self) -> np.ndarray:
        """(C, 3) world positions of the entities, metres (gripper = palm centre)."""
        return self.data.xpos[self.entity_bodies].copy()

    def success(self) -> bool:
        """Whether every object reached its goal."""
        return all(self.success_breakdown().values())

    def with_variation(self, variation: SceneVariation | None) -> Scene:
        """This scene type built with ``variation`` (cached per variation)."""
        if variation is None or variation.is_identity:
            return self if self.variation is None else type(self)()
        if variation == self.variation:
            return self
        if variation not in self._variants:
            if len(self._variants) >= 4:  # keep a few compiled variants, not an unbounded cache
                self._variants.pop(next(iter(self._variants)))
            self._variants[variation] = type(self)(variation)
        return self._variants[variation]

    # ----------------------------------------------------------------- state helpers
    def body_pos(self, obj: str) -> np.ndarray:
        """(3,) world position of an object body."""
        return self.data.xpos[self.model.body(obj).id]

    def body_pose(self, obj: str) -> tuple[np.ndarray, np.ndarray]:
        """(3,) position and (4,) wxyz quaternion of an object body."""
        b = self.model.body(obj).id
        return self.data.xpos[b], self.data.xquat[b]

    def body_linvel(self, obj: str) -> np.ndarray:
        """(3,) world linear velocity of an object (its free joint's qvel)."""
        i = self._dof[obj]
        return self.data.qvel[i : i + 3]

    def set_free_pose(self, obj: str, pos: Sequence[float], yaw: float) -> None:
        """Place an object's free joint at ``pos`` with rotation ``yaw`` about z, at rest."""
        j = self.model.body(obj).jntadr[0]
        a = self.model.jnt_qposadr[j]
        self.data.qpos[a : a + 3] = pos
        self.data.qpos[a + 3 : a + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        d = self._dof[obj]
        self.data.qvel[d : d + 6] = 0.0

    def set_gripper_home(self, pos: Sequence[float]) -> None:
        """Put the hand and its mocap target at ``pos`` (yaw 0, fingers closed)."""
        j = self.model.body("hand").jntadr[0]
        a = self.model.jnt_qposadr[j]
        self.data.qpos[a : a + 3] = pos
        self.data.qpos[a + 3 : a + 7] = (1.0, 0.0, 0.0, 0.0)
        self.data.mocap_pos[self.gripper.mocap] = pos
        self.data.mocap_quat[self.gripper.mocap] = (1.0, 0.0, 0.0, 0.0)
