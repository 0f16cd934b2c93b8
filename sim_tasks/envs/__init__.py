"""Gymnasium environments of the simulated tasks (issue #19).

``import sim_tasks.envs`` registers ``watchdog/TableSetting-v0`` and
``watchdog/ConveyorSorting-v0`` (:class:`WatchdogEnv`; keyword arguments: ``embodiment``,
``camera``, ``image_size``, ``fps``, ``perception``, ``images``, ``variation``, ``max_frames``,
``render_mode``, ``action_mode``: ``"ee"``, ``"ee_delta"`` or ``"joint"``, see
:mod:`sim_tasks.envs.actions`). :class:`ExpertPolicy` is the scripted controller as a policy; the wrappers
inject failures (:class:`failure_injectors.wrappers.InjectFailure`), watch the episode with a calibrated detector
(:class:`Watchdog`) and write what ran (:class:`RecordEpisodes`). See docs/gym.md.
"""

from __future__ import annotations

import gymnasium as gym

from .actions import ACTION_MODES
from .env import EMBODIMENTS, WatchdogEnv
from .expert import ExpertPolicy, run_episode
from .natural import NATURAL_MODES, natural_failure
from .wrappers import RecordEpisodes, Watchdog

ENV_IDS = {
    "table_setting": "watchdog/TableSetting-v0",
    "conveyor_sorting": "watchdog/ConveyorSorting-v0",
}

for _task, _id in ENV_IDS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point="sim_tasks.envs.env:WatchdogEnv", kwargs={"task": _task})

__all__ = [
    "ACTION_MODES",
    "EMBODIMENTS",
    "ENV_IDS",
    "NATURAL_MODES",
    "ExpertPolicy",
    "RecordEpisodes",
    "Watchdog",
    "WatchdogEnv",
    "natural_failure",
    "run_episode",
]
