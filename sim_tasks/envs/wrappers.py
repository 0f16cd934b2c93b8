"""Wrappers of :class:`~sim_tasks.envs.env.WatchdogEnv`: inject, watch, record (issue #19).

Order them inside out as ``RecordEpisodes(Watchdog(InjectFailure(env, ...), ...), path)``; any
order works for the recorded Episode, because each wrapper edits the Episode through the env's
``finish_hooks``, which run whenever and however the episode ends (settled, time limit, safe
stop).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from ..errors import SimError
from ..rollout import rollout


def _base(env: gym.Env[Any, Any]) -> Any:
    from .env import WatchdogEnv

    u = env.unwrapped
    if not isinstance(u, WatchdogEnv):
        raise SimError(f"{type(u).__name__} is not a WatchdogEnv")
    return u


class InjectFailure(gym.Wrapper[Any, Any, Any, Any]):
    """Inject a failure mode (and/or benign variations) with the injectors of ``watchdog generate``.

    ``reset(seed=s)`` samples the injectors' parameters exactly as
    :func:`failure_injectors.make_episode` does for scene seed ``s`` and ``attempt`` (the
    injectors' own rng streams, the episode's initial state), simulates the nominal twin
    (same scene, seed and benign variations, physics only), and hands the hooks to the env.
    Each step then labels the run causally: ``info["label"]`` is 1 from the first recorded frame
    at which any recorded array departs from the twin (``info["onset_step"]``; positions
    compared where valid); the finished Episode carries the same labels as ``make_episode``
    (:func:`failure_injectors.first_difference` on the whole episode), its ``meta["injection"]``
    and ``meta["outcome"]`` (the task check).

    Args:
        env: A WatchdogEnv (possibly wrapped).
        mode: A failure mode of the env's task, or None / ``"nominal"`` (benign variations
            only).
        benign: Benign variations to apply alongside.
        attempt: Injector attempt index (``make_episode``'s ``attempt``).
        **params: Options of ``mode``'s injector, e.g. ``magnitude=(0.05, 0.08)``.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        mode: str | None = None,
        *,
        benign: Sequence[str] = (),
        attempt: int = 0,
        **params: Any,
    ) -> None:
        super().__init__(env)
        from failure_injectors import check_modes, make_injector

        u = _base(env)
        self.task = u.task
        if mode == "nominal":  # watchdog.episode.NOMINAL, an Episode's failure when it has none
            mode = None
        failures = check_modes(self.task, [mode] if mode else [], "failure")
        self.benign = tuple(check_modes(self.task, list(benign), "benign"))
        self.failure = failures[0] if failures else None
        self.attempt = int(attempt)
        self._inj_f = make_injector(self.failure, self.task, **params) if self.failure else None
        self._inj_b = [make_injector(b, self.task) for b in self.benign]
        self.twin: Any = None
        self.onset_step: int | None = None
        self.params: dict[str, Any] = {}
        u.finish_hooks.append(self._label)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        from failure_injectors.runner import sample_injection

        u = _base(self.env)
        if seed is None:
            seed = int(self.np_random.integers(2**31 - 1))
        # The very draw make_episode makes, on the env's own scene (its variation merged in).
        draw = sample_injection(
            u.scene_for(None), u.scene_for, seed, self.attempt, self._inj_f, self._inj_b
        )
        self._plan0, self._benign_params = draw.plan0, draw.benign_params
        cbs_b = draw.benign_callbacks
        plan_hook: Any = None
        cbs_f: tuple[Any, ...] = ()
        self.params, self.twin, self.onset_step = draw.fail_params, None, None
        if draw.fail_hooks is not None:
            plan_hook, cbs_f = draw.fail_hooks.plan_hook, tuple(draw.fail_hooks.step_callbacks)
            self.twin = rollout(
                draw.scene, seed, step_callbacks=cbs_b, image_size=u.image_size, fps=u.fps
            )
        u.set_hooks(plan_hook, cbs_b + cbs_f, draw.variation)
        self._seed = int(seed)
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, self._annotate(obs, info)

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._annotate(obs, info)

    def _annotate(self, obs: Any, info: dict[str, Any]) -> dict[str, Any]:
        t = int(info["frame"])
        if self.twin is not None and self.onset_step is None and info["recorded"]:
            if self._departs(t, obs):
                self.onset_step = t
        info["failure"] = self.failure
        info["onset_step"] = self.onset_step
        info["label"] = int(self.onset_step is not None and t >= self.onset_step)
        info["injection_params"] = self.params
        return info

    def _departs(self, t: int, obs: Mapping[str, np.ndarray]) -> bool:
        twin = self.twin
        if t >= twin.T:
            return True
        sim = _base(self.env).sim
        rec = sim.last_record()
        for f in ("world_positions", "actions", "proprio"):
            if not np.array_equal(rec[f], getattr(twin, f)[t]):
                return True
        if _base(self.env).perception == "mask":
            return False  # the twin is physics only: the physical arrays decide (onset.py)
        valid = obs["valid"].astype(bool)
        if not np.array_equal(valid, twin.valid[t]):
            return True
        return not np.array_equal(obs["tracks"][valid], twin.positions[t][valid])

    def _label(self, ep: Any) -> Any:
        """The finished Episode labelled as ``make_episode`` labels it."""
        from failure_injectors import ALL_FIELDS, PHYSICAL_FIELDS, first_difference, outcome

        u = _base(self.env)
        meta = dict(ep.meta)
        meta["outcome"] = outcome(u.scene, ep, self._plan0)
        meta["benign_params"] = self._benign_params
        meta["perception"] = u.perception
        changes: dict[str, Any] = {"benign": self.benign}
        meta["injection"] = None
        if self._inj_f is not None:
            stopped = meta.get("stopped_at_frame") is not None
            fields = ALL_FIELDS if u.perception == "projection" else PHYSICAL_FIELDS
            onset = self.onset_step if stopped else first_difference(ep, self.twin, fields)
            self.onset_step = onset
            meta["injection"] = {
                "kind": self._inj_f.name,
                "onset_step": onset,
                "affected": self._inj_f.affected(self.params),
                "params": self.params,
                "attempt": self.attempt,
                "seed": self._seed,
                "options": {
                    k: list(v) if isinstance(v, tuple) else v for k, v in self._inj_f.config.items()
                },
            }
            if onset is not None and onset < ep.T:
                labels = (np.arange(ep.T) >= onset).astype(np.int8)
                changes.update(failure=self.failure, onset_step=onset, labels=labels)
        changes["meta"] = meta
        return ep.replace(**changes)


class Watchdog(gym.Wrapper[Any, Any, Any, Any]):
    """Watch the episode with a fitted detector and its conformal calibrator.

    On every recorded frame the observation's tracks go through an
    :class:`~watchdog.online.OnlineMonitor` (scores equal to the detector's batch scores, alarms
    to the calibrator's causal rule). ``info["watchdog"]`` holds, at every step, the last
    frame's ``score``, ``statistic`` (the calibrator's W_t), ``alarm``, ``entity_scores`` ((C,)
    or None where the detector does not attribute), ``frame`` and ``alarm_entities`` (the
    ranking at the first alarm, end effectors left out). With ``stop_on_alarm`` the episode is
    truncated at the first alarm (the paper's safe stop, B.4.3): the Episode ends with the
    alarming frame, as ``rollout(on_record=...)`` returning True does.

    Args:
        env: A WatchdogEnv (possibly wrapped) at the detector's image size and fps.
        detector: A fitted detector of the env's task.
        calibrator: A fitted :class:`~watchdog.calibration.ConformalCalibrator`.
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
        from watchdog.online import OnlineMonitor

        self.monitor = OnlineMonitor(detector, calibrator)
        self.stop_on_alarm = bool(stop_on_alarm)
        self._state: dict[str, Any] = {}
        self._stopped = False

    def _template(self) -> Any:
        from watchdog.episode import Episode

        u = _base(self.env)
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
            u = _base(self.env)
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
                u = _base(self.env)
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
        _base(env).episode_listeners.append(self.episodes.append)  # after every finish hook

    def flush(self) -> dict[str, Any] | None:
        """Write the episodes collected so far; the summary of the writer."""
        if not self.episodes:
            return None
        from watchdog.formats import write_dataset

        return write_dataset({self.split: self.episodes}, self.path, self.format, overwrite=True)

    def close(self) -> None:
        self.flush()
        super().close()
