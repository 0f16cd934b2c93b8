"""The gymnasium face of the injectors: :class:`InjectFailure` wraps a
:class:`~sim_tasks.envs.env.WatchdogEnv` and injects a failure mode (and/or benign variations)
exactly as ``watchdog generate`` does (issue #19).

It lives here, not in :mod:`sim_tasks.envs`, because the testbed's layers run one way: the
injectors build on the scenes, never the reverse (``pyproject.toml``, import-linter contracts).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from sim_tasks.envs.env import unwrapped_env
from sim_tasks.outcome import outcome
from sim_tasks.rollout import rollout

from .onset import ALL_FIELDS, PHYSICAL_FIELDS, first_difference
from .registry import check_modes, make_injector
from .runner import sample_injection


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

        u = unwrapped_env(env)
        self.task = u.task
        if (
            mode == "nominal"
        ):  # watchdog.core.episode.NOMINAL, an Episode's failure when it has none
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

        u = unwrapped_env(self.env)
        if seed is None:
            seed = int(self.np_random.integers(2**31 - 1))
        # The very draw make_episode makes, on the env's own scene (its variation merged in).
        draw = sample_injection(
            u.scene_for(None), u.scene_for, seed, self.attempt, self._inj_f, self._inj_b
        )
        self._plan0, self._benign_params = draw.plan0, draw.benign_params
        self.params, self.twin, self.onset_step = draw.fail_params, None, None
        if draw.fail_hooks is not None:
            self.twin = rollout(
                draw.scene,
                seed,
                step_callbacks=draw.benign_callbacks,
                image_size=u.image_size,
                fps=u.fps,
            )
        u.set_hooks(draw.plan_hook, draw.step_callbacks, draw.variation)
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
        sim = unwrapped_env(self.env).sim
        assert sim is not None  # called from step(), after reset()
        rec = sim.last_record()
        for f in ("world_positions", "actions", "proprio"):
            if not np.array_equal(rec[f], getattr(twin, f)[t]):
                return True
        if unwrapped_env(self.env).perception == "mask":
            return False  # the twin is physics only: the physical arrays decide (onset.py)
        valid = obs["valid"].astype(bool)
        if not np.array_equal(valid, twin.valid[t]):
            return True
        return not np.array_equal(obs["tracks"][valid], twin.positions[t][valid])

    def _label(self, ep: Any) -> Any:
        """The finished Episode labelled as ``make_episode`` labels it."""

        u = unwrapped_env(self.env)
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
