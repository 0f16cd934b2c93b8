"""The Scene protocol: build -> reset(rng) -> plan -> step -> observe -> success.

A scene (dm_control composer in spirit, much smaller) owns one compiled MuJoCo model and its data.
Its hooks, in the order a rollout calls them:

1. ``mjcf()`` returns the scene's XML, assembled from parts (:mod:`sim_tasks.mjcf`); the
   constructor compiles it through :class:`mujoco.MjSpec` after applying an optional
   :class:`~sim_tasks.mjcf.SceneVariation` (distractors, camera, lighting, any spec edit).
2. ``reset(rng)`` resets the physics, draws *every* random scene parameter from ``rng`` (and from
   nothing else, so an injector's own rng can never perturb scene sampling) via ``sample(rng)``,
   and writes them into the model and data via ``apply(params)``. A scene built under a
   variation whose edits include a :class:`SceneStress` (the stress distribution of learned
   policies, :mod:`failure_injectors.stress`) draws a wider layout there and, with a belt, a
   faster or slower belt (:attr:`Scene.stress`; None for every nominal scene, whose draws are
   then unchanged bit for bit).
3. ``make_plan()`` returns the nominal, editable :class:`~sim_tasks.plan.Plan`.
4. ``step()`` advances the physics by one control step (``control_substeps`` physics steps).
5. ``observe()`` returns the (C, 3) ground-truth world positions of the entities.
6. ``success()`` / ``success_breakdown()`` judge the final state against the *nominal* goals
   drawn at reset, never against the (possibly edited) plan.

Entities are the objects followed by the embodiment's end effectors (issue 18): ``gripper`` for
the mocap gripper and the single arms, ``left_gripper`` and ``right_gripper`` for ALOHA. The robot
comes from :mod:`sim_tasks.embodiments` (``Scene(variation, embodiment="so101")``); the class-level
``entity_names`` / ``entity_classes`` are those of the default one-gripper embodiment, and each
instance holds its own.
"""

from __future__ import annotations

import abc
import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from ._gl import mujoco
from .embodiments import DEFAULT_EMBODIMENT, get_embodiment
from .embodiments.base import Embodiment, Hand
from .errors import SimError
from .mjcf import EditChain, SceneVariation, compile_model
from .plan import Plan


@dataclasses.dataclass(frozen=True)
class SceneStress:
    """Stress factors for a scene's own random draws (issue #19 item 5): the scene hook.

    Mass and friction are model edits, but the layout and the belt speed are drawn by
    :meth:`Scene.sample` from the scene rng, so a spec edit cannot reach them. This object rides
    in a :class:`~sim_tasks.mjcf.SceneVariation`'s ``edit`` (alone or in an
    :class:`~sim_tasks.mjcf.EditChain`; as a spec edit it changes nothing), so the scene the env
    compiles for the episode's variation carries it (:attr:`Scene.stress`) and its ``sample``
    applies it, still drawing from the scene rng alone (same seed, same layout). Frozen and
    hashable like every edit (the scene cache keys on the variation).

    Attributes:
        layout: Widening of the scene's random layout, >= 1 (1 = nominal ranges). Each scene
            says what it widens (:attr:`Scene.stress_factors`; table_setting: start-slot
            spacing, jitter and workspace shift; conveyor_sorting: lateral spread and the
            first item's spawn range).
        belt_speed: Factor on the belt speed drawn by a scene with a belt, > 0 (1 = nominal);
            scenes without one ignore it.
    """

    layout: float = 1.0
    belt_speed: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.layout) and 1.0 <= self.layout <= 3.0):
            raise SimError(f"SceneStress: layout must be in [1, 3], got {self.layout!r}")
        if not (math.isfinite(self.belt_speed) and 0.1 <= self.belt_speed <= 10.0):
            raise SimError(f"SceneStress: belt_speed must be in [0.1, 10], got {self.belt_speed!r}")

    def __call__(self, spec: Any) -> None:
        """A spec edit that edits nothing: the factors act in :meth:`Scene.sample`."""

    @property
    def is_identity(self) -> bool:
        return self.layout == 1.0 and self.belt_speed == 1.0


def scene_stress(variation: SceneVariation | None) -> SceneStress | None:
    """The :class:`SceneStress` among ``variation``'s edits (None without one).

    Raises:
        SimError: The variation carries two (merging them would be a guess).
    """
    if variation is None or variation.edit is None:
        return None
    found: list[SceneStress] = []
    todo: list[Any] = [variation.edit]
    while todo:
        e = todo.pop()
        if isinstance(e, EditChain):
            todo.extend(e.edits)
        elif isinstance(e, SceneStress):
            found.append(e)
    if len(found) > 1:
        raise SimError(f"scene variation carries {len(found)} SceneStress edits; give one")
    return found[0] if found else None


class Scene(abc.ABC):
    """Base class of the simulated scenes.

    Class attributes to set in a subclass:
        name: Registry and ``Episode.task`` name.
        entity_names: The entity names with the one-gripper embodiment: objects first,
            ``"gripper"`` last (an instance's follow its embodiment's end effectors).
        class_names: The scene's coarse class vocabulary (the last class is the gripper's).
        entity_classes: (C,) index into ``class_names`` per entity (same convention).
        default_embodiment: The paper's robot for this task (``rollout`` and ``watchdog
            generate`` still default to ``"gripper"``).
        default_fps: Recording rate used when ``rollout(fps=None)``.
        round_objects: Objects whose grasp yaw does not matter.
        camera_name: The MJCF camera of the default view: it records the episode's one video
            and gives the positions unless ``rollout(cameras=..., track_camera=...)`` says
            otherwise (issue 18 item 4).
        view_aliases: Further view names for MJCF cameras (``{"top": "main"}``: the default
            camera is the scene's top view; the alias names it in multi-view recordings).
        timestep: Physics step, seconds.
        control_substeps: Physics steps per control step.
        stress_factors: The :class:`SceneStress` factors this scene's ``sample`` applies.
        settle_s: Recording continues this long after the controller is done.
        max_duration_s: Hard cap on an episode's length.

    Args:
        variation: Benign model changes applied before compilation; None for the nominal model.
        embodiment: The robot (a registered name or an :class:`Embodiment`).
    """

    name: ClassVar[str]
    # class-level values describe the one-gripper embodiment; __init__ sets the instance's
    entity_names: tuple[str, ...]
    class_names: ClassVar[tuple[str, ...]]
    entity_classes: tuple[int, ...]
    default_embodiment: ClassVar[str] = DEFAULT_EMBODIMENT
    default_fps: ClassVar[float]
    round_objects: ClassVar[frozenset[str]] = frozenset()
    camera_name: ClassVar[str] = "main"
    view_aliases: ClassVar[Mapping[str, str]] = {}
    timestep: ClassVar[float] = 1.0 / 240.0
    control_substeps: ClassVar[int] = 4
    stress_factors: ClassVar[tuple[str, ...]] = ()
    settle_s: ClassVar[float] = 0.6
    max_duration_s: ClassVar[float] = 60.0

    def __init__(
        self,
        variation: SceneVariation | None = None,
        embodiment: str | Embodiment = DEFAULT_EMBODIMENT,
    ) -> None:
        self.embodiment: Embodiment = get_embodiment(embodiment)
        self.embodiment.check_task(self.name)
        self.variation = None if variation is None or variation.is_identity else variation
        #: the stress factors for ``sample`` (None: nominal draws), carried by the variation
        self.stress: SceneStress | None = scene_stress(self.variation)
        cls = type(self)
        self.objects: tuple[str, ...] = cls.entity_names[:-1]
        ees = self.embodiment.end_effectors
        self.entity_names = (*self.objects, *ees)
        self.entity_classes = (*cls.entity_classes[:-1], *[cls.entity_classes[-1]] * len(ees))
        self.model = compile_model(self.mjcf(), self.variation, self._add_robot)
        self.data = mujoco.MjData(self.model)
        self.gripper: Hand = self.embodiment.bind(self.model, self.data, self.objects)
        self.gripper.set_control_dt(self.control_dt)
        self.entity_bodies = np.array(
            [self.model.body(o).id for o in self.objects] + list(self.gripper.entity_bodies)
        )  # (C,)
        self._dof = {
            o: int(self.model.jnt_dofadr[self.model.body(o).jntadr[0]]) for o in self.objects
        }
        self._eq_data0 = self.model.eq_data.copy()
        self.params: dict[str, Any] = {}
        self._variants: dict[SceneVariation, Scene] = {}
        self._robots: dict[str, Scene] = {}

    # ----------------------------------------------------------------- hooks to implement
    @abc.abstractmethod
    def mjcf(self) -> str:
        """The scene's MJCF XML (before variation)."""

    @abc.abstractmethod
    def sample(self, rng: np.random.Generator) -> dict[str, Any]:
        """Draw every random scene parameter from ``rng``; JSON-serialisable values only.

        With :attr:`stress` set, the scene widens its ranges by its factors (still from ``rng``
        alone); without it, the nominal draws.
        """

    @abc.abstractmethod
    def apply(self, params: dict[str, Any]) -> None:
        """Write sampled parameters into ``self.model`` / ``self.data`` (poses, belt speed, ...)."""

    @abc.abstractmethod
    def nominal_plan(self) -> Plan:
        """The scene's nominal plan for the current episode, before the embodiment's arm choice."""

    @abc.abstractmethod
    def success_breakdown(self) -> dict[str, bool]:
        """Per-object task success in the current state."""

    @abc.abstractmethod
    def support_height(self, obj: str) -> float:
        """World z of the surface an object is picked from (table top, belt)."""

    # ----------------------------------------------------------------- lifecycle
    def _add_robot(self, spec: Any) -> None:
        self.embodiment.add_to(spec, self.name, self.objects)

    def robot_xml(self, home: Sequence[float]) -> str:
        """The embodiment's bodies for the scene's ``<worldbody>`` text (mocap gripper only)."""
        return self.embodiment.worldbody_xml(self.name, home)

    def robot_model_xml(self) -> str:
        """The embodiment's sections after ``</worldbody>`` (mocap gripper only)."""
        return self.embodiment.model_xml(self.name, self.objects)

    def make_plan(self) -> Plan:
        """The nominal plan for the current episode (call after ``reset``): the scene's
        :meth:`nominal_plan` with the embodiment's arm per task (:meth:`Embodiment.assign_arms`)."""
        return self.embodiment.assign_arms(self.nominal_plan(), self)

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
            return self if self.variation is None else type(self)(None, self.embodiment)
        if variation == self.variation:
            return self
        if variation not in self._variants:
            if len(self._variants) >= 4:  # keep a few compiled variants, not an unbounded cache
                self._variants.pop(next(iter(self._variants)))
            self._variants[variation] = type(self)(variation, self.embodiment)
        return self._variants[variation]

    def with_embodiment(self, embodiment: str | Embodiment | None) -> Scene:
        """This scene type, with this variation, built for ``embodiment`` (cached per name);
        None keeps this scene."""
        if embodiment is None:
            return self
        emb = get_embodiment(embodiment)
        if emb.name == self.embodiment.name:
            return self
        if emb.name not in self._robots:
            self._robots[emb.name] = type(self)(self.variation, emb)
        return self._robots[emb.name]

    # ----------------------------------------------------------------- views
    def views(self) -> tuple[str, ...]:
        """The views this scene can record: its MJCF cameras in model order (the scene's own,
        then the embodiment's, e.g. ALOHA's ``left_wrist`` / ``right_wrist``), then the aliases."""
        m = self.model
        names = [m.camera(i).name for i in range(m.ncam)]
        return (*names, *(a for a in self.view_aliases if a not in names))

    def view_camera(self, view: str) -> str:
        """The MJCF camera that renders ``view``.

        Raises:
            SimError: ``view`` is not one of :meth:`views` (the message lists them).
        """
        m = self.model
        cam = self.view_aliases.get(view, view) if isinstance(view, str) else None
        if cam is None or not any(m.camera(i).name == cam for i in range(m.ncam)):
            raise SimError(
                f"unknown camera {view!r} for {self.name} on {self.embodiment.name}; "
                f"available: {', '.join(self.views())}"
            )
        return cam

    def view_is_moving(self, view: str) -> bool:
        """Whether ``view``'s camera rides on a body (a wrist camera) rather than the world."""
        return int(self.model.cam_bodyid[self.model.camera(self.view_camera(view)).id]) != 0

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
        """Put the robot in its home configuration with the end effector at ``pos`` (or at the
        embodiment's own home for this task, :meth:`Embodiment.home`)."""
        self.gripper.set_home(self.embodiment.home(self.name, pos))
