"""MuJoCo simulation testbed: table-setting and conveyor waste-sorting scenes (issue #3).

``import sim_tasks`` picks the offscreen GL backend (``MUJOCO_GL``, default ``egl``, fallback
``osmesa``) before mujoco is imported; ``import watchdog`` never imports mujoco.

Typical use::

    import sim_tasks
    scene = sim_tasks.make_scene("table_setting")          # compile once, reuse
    ep = sim_tasks.rollout(scene, seed=0)                   # physics only, ~0.1-0.2 s
    ep = sim_tasks.rollout(scene, seed=0, render=True, video_path="runs/ts0.mp4")

Scenes (:data:`SCENES`): ``table_setting`` (plate, fork, knife, glass, gripper; 15 fps, ~20-30 s)
and ``conveyor_sorting`` (plastic, can, gripper; 30 fps, ~9-14 s).

Robots (:data:`EMBODIMENTS`, :mod:`sim_tasks.embodiments`): ``make_scene(name, embodiment="so101")``
or ``rollout(scene, seed, embodiment=...)``; ``"gripper"`` (the floating mocap gripper) is the
default, ``available_embodiments()`` lists the robots whose asset packages are installed.

Hooks for failure injectors and benign variations (no scene edits needed):

* plan edits -- ``rollout(..., plan_hook=fn)``; ``fn(plan, scene)`` edits the
  :class:`Plan` of :class:`PickPlace` tasks (``offset_target``, ``swap_targets``, ``remove``,
  ``reorder``, ``set_target``) or returns a new one. ``scene.bins`` gives the sorting bins.
* step callbacks -- ``rollout(..., step_callbacks=[cb])``; ``cb(step, ctx)`` runs every 60 Hz
  control step with a :class:`StepContext`: ``ctx.phase`` (:class:`PhaseInfo`: task, object,
  phase name, ``carrying``), ``ctx.controller.drop()``, ``ctx.mark(event, **info)`` (logged to
  ``meta["events"]`` with its frame index), ``ctx.model`` / ``ctx.data``.
* model variations -- ``rollout(..., variation=SceneVariation(...))`` or
  ``make_scene(name, variation)``: :class:`Distractor` bodies, ``camera_shift``, lighting, or any
  ``edit(spec)`` on the :class:`mujoco.MjSpec` before compilation.
* online monitoring -- ``rollout(..., on_record=fn)``; ``fn(frame, positions (C, 2), valid (C,))``
  sees each frame's observation as it is recorded; returning True stops the rollout (safe stop).
* randomness -- scenes draw only from ``scene_rng(seed)`` (stream :data:`SCENE_STREAM`);
  injectors use their own stream, e.g. ``np.random.default_rng([seed, 1])``.
* ground truth -- ``scene.success()``, ``scene.success_breakdown()`` (also in ``ep.meta``),
  ``ep.world_positions``; events (grasp, release, drop, ...) in ``ep.meta["events"]``.
"""

from __future__ import annotations

from watchdog.core.errors import UnknownNameError

from . import _gl  # noqa: F401  (before anything imports mujoco: it sets MUJOCO_GL)
from .camera import PinholeCamera
from .controller import PhaseInfo, ScriptedController
from .conveyor_sorting import ConveyorSorting
from .embodiments import (
    DEFAULT_EMBODIMENT,
    EMBODIMENTS,
    Embodiment,
    Hand,
    available_embodiments,
    get_embodiment,
)
from .errors import SimError
from .mjcf import Distractor, SceneVariation
from .plan import PickPlace, Plan
from .rollout import SCENE_STREAM, StepContext, rollout, scene_rng
from .scene import Scene
from .table_setting import TableSetting

SCENES: dict[str, type[Scene]] = {
    TableSetting.name: TableSetting,
    ConveyorSorting.name: ConveyorSorting,
}


def make_scene(
    name: str, variation: SceneVariation | None = None, embodiment: str = DEFAULT_EMBODIMENT
) -> Scene:
    """Build a registered scene by name, with the robot ``embodiment`` (:data:`EMBODIMENTS`).

    Raises:
        watchdog.core.errors.UnknownNameError: ``name`` is not in :data:`SCENES`.
        SimError: unknown embodiment, its assets missing, or no set-up for this task.
    """
    try:
        cls = SCENES[name]
    except (KeyError, TypeError):
        raise UnknownNameError(
            f"unknown scene {name!r}; known scenes: {', '.join(SCENES)}"
        ) from None
    return cls(variation, embodiment)


__all__ = [
    "DEFAULT_EMBODIMENT",
    "EMBODIMENTS",
    "SCENES",
    "SCENE_STREAM",
    "ConveyorSorting",
    "Distractor",
    "Embodiment",
    "Hand",
    "PhaseInfo",
    "PickPlace",
    "PinholeCamera",
    "Plan",
    "Scene",
    "SceneVariation",
    "ScriptedController",
    "SimError",
    "StepContext",
    "TableSetting",
    "available_embodiments",
    "get_embodiment",
    "make_scene",
    "rollout",
    "scene_rng",
]
