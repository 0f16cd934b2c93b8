"""Wrappers of :class:`~sim_tasks.envs.env.WatchdogEnv`: inject, watch, record (issue #19).

Order them inside out as ``RecordEpisodes(Watchdog(InjectFailure(env, ...), ...), path)`` (:class:`failure_injectors.wrappers.InjectFailure`); any
order works for the recorded Episode, because each wrapper edits the Episode through the env's
``finish_hooks``, which run whenever and however the episode ends (settled, time limit, safe
stop).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from watchdog.core.episode import Episode
from watchdog.formats import write_dataset
from watchdog.online.monitor import OnlineMonitor

from ..errors import SimError
from .env import unwrapped_env


class Watchdog(gym.Wrapper[Any, Any, Any, Any]):
    """Watch the episode with a fitted detector and its conformal calibrator.

    On every recorded frame the observation's tracks go through an
    :class:`~watchdog.online.monitor.OnlineMonitor` (scores equal to the detector's batch scores, alarms
    to the calibrator's causal rule). ``info["watchdog"]`` holds, at every step, the last
    frame's ``score``, ``statistic`` (the calibrator's W_t), ``alarm``, ``entity_scores`` ((C,)
    or None where the detector does not attribute), ``frame`` and ``alarm_entities`` (the
    ranking at the first alarm, end effectors left out). With ``stop_on_alarm`` the episode is
    truncated at the first alarm (the paper's safe stop, B.4.3): the Episode ends with the
    alarming frame, as ``rollout(on_record=...)`` returning True does.

    Args:
        env: A WatchdogEnv (possibly wrapped) at the detector's image size and fps.
        detector: A fitted detector of the env's task.
        calibrator: A fitted :class:`~watchdog.calibration.conformal.ConformalCalibrator`.
        stop_on_alarm: Truncate at the first alarm.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        detector: Any,
        calibrator: Any,
        stop_on_alarm: bool = True,
    ) -> None:
        super().__init__(env)
        self.monitor = OnlineMonitor(detector, calibrator)
        self.stop_on_alarm = bool(stop_on_alarm)
        self._state: dict[str, Any] = {}
        self._stopped = False

    def _template(self) -> Any:
        u = unwrapped_env(self.env)
        C = len(u.entity_names)
        return Episode(
            task=u.task,
            entity_names=u.entity_names,
            entity_classes=u.entity_classes,
            positions=np.zeros((1, C, 2)),
            valid=np.ones((1, C), bool),
            labels=np.zeros(1, np.int8),
            image_size=u.image_size,
            fps=u.fps,
            episode_id=f"{u.task}-live",
        )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.monitor.reset(self._template())
        self._stopped = False
        self._state = {
            "score": None,
            "statistic": None,
            "alarm": False,
            "entity_scores": None,
            "frame": None,
            "alarm_entities": None,
        }
        self._stopped = self._watch(obs, info)
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        if self._stopped:  # alarm on frame 0: stopped at reset, the first step says so
            u = unwrapped_env(self.env)
            info = u._info()
            info["watchdog"] = dict(self._state)
            return u._observation(), 0.0, False, True, info
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._watch(obs, info) and not (terminated or truncated):
            truncated = True
        return obs, reward, terminated, truncated, info

    def _watch(self, obs: Mapping[str, np.ndarray], info: dict[str, Any]) -> bool:
        """Score a newly recorded frame; True when it raised the (first) alarm and stopped."""
        stop = False
        if info["recorded"]:
            score, alarm = self.monitor.update((obs["tracks"], obs["valid"].astype(bool)))
            log = self.monitor.log
            first = alarm and log.first_alarm == len(log.scores) - 1
            self._state.update(
                score=score,
                statistic=log.statistics[-1],
                alarm=alarm,
                entity_scores=None if not log.entity_scores else log.entity_scores[-1].copy(),
                frame=int(info["frame"]),
                alarm_entities=log.alarm_entities,
            )
            if first and self.stop_on_alarm:
                u = unwrapped_env(self.env)
                assert u.sim is not None  # step() runs after reset()
                if not u.sim.finished:
                    u.safe_stop()
                    stop = True
        info["watchdog"] = dict(self._state)
        return stop


class RecordEpisodes(gym.Wrapper[Any, Any, Any, Any]):
    """Collect every finished Episode and write them with the dataset writers on ``close()``.

    Args:
        env: A WatchdogEnv (possibly wrapped).
        path: Output directory (written atomically; replaced if it exists).
        format: ``"native"`` (HDF5 split files + manifest) or ``"lerobot"`` (LeRobot v3).
        split: The split the episodes are written to.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        path: str | os.PathLike[str],
        format: str = "native",
        split: str = "train",
    ) -> None:
        super().__init__(env)
        if format not in ("native", "lerobot"):
            raise SimError(f"RecordEpisodes: format {format!r}: choose native or lerobot")
        self.path, self.format, self.split = os.fspath(path), format, split
        self.episodes: list[Any] = []
        unwrapped_env(env).episode_listeners.append(self.episodes.append)  # after every finish hook

    def flush(self) -> dict[str, Any] | None:
        """Write the episodes collected so far; the summary of the writer."""
        if not self.episodes:
            return None
        return write_dataset({self.split: self.episodes}, self.path, self.format, overwrite=True)

    def close(self) -> None:
        self.flush()
        super().close()
