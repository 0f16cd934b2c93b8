"""MuJoCo simulation testbed: table-setting and conveyor waste-sorting scenes (issue #3).

``import sim_tasks`` picks the offscreen GL backend (``MUJOCO_GL``, default ``egl``, fallback
``osmesa``) before mujoco is imported; ``import watchdog`` never imports mujoco.

Typical use::

    import sim_tasks
    scene = sim_tasks.make_scene("table_setting")
    ep = sim_tasks.rollout(scene, seed=0, render=True, video_path="runs/ts0.mp4")
"""

from __future__ import annotations

from . import _gl  # noqa: F401  (must come first: sets MUJOCO_GL before mujoco is imported)
from .camera import PinholeCamera
from .controller import PhaseInfo, ScriptedController
from .conveyor_sorting import ConveyorSorting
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


def make_scene(name: str, variation: SceneVariation | None = None) -> Scene:
    """Build a registered scene by name.

    Raises:
        watchdog.errors.UnknownNameError: ``name`` is not in :data:`SCENES`.
    """
    from watchdog.errors import UnknownNameError

    try:
        cls = SCENES[name]
    except (KeyError, TypeError):
        raise UnknownNameError(
            f"unknown scene {name!r}; known scenes: {', '.join(SCENES)}"
        ) from None
    return cls(variation)


__all__ = [
    "SCENES",
    "SCENE_STREAM",
    "ConveyorSorting",
    "Distractor",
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
    "make_scene",
    "rollout",
    "scene_rng",
]
