"""``ExpertPolicy``: the scripted controller of :mod:`sim_tasks.controller` as a policy."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import SimError


class ExpertPolicy:
    """The scripted pick-and-place expert, acting on a :class:`WatchdogEnv` through its actions.

    The env runs the scripted controller alongside whoever acts (its phase is in ``info``), and
    ``info["expert_action"]`` is that controller's (5,) command for the step about to be
    simulated. The expert returns it; stepping the env with it runs exactly the loop of
    :func:`sim_tasks.rollout`, so the recorded Episode has ``rollout``'s digest.

    Example::

        env = gym.make("watchdog/TableSetting-v0")
        expert = ExpertPolicy()
        obs, info = env.reset(seed=0)
        done = False
        while not done:
            obs, r, term, trunc, info = env.step(expert(obs, info))
            done = term or trunc
        episode = env.unwrapped.episode
    """

    def reset(self, seed: int = 0) -> None:
        """Nothing to reset: the expert's state lives in the env's controller."""

    def __call__(self, observation: Any, info: dict[str, Any]) -> np.ndarray:
        """(5,) the expert's command for this step."""
        action = info.get("expert_action")
        if action is None:
            raise SimError("ExpertPolicy: info has no expert_action (is the episode over?)")
        return np.array(action, dtype=np.float64, copy=True)

    act = __call__


def run_episode(env: Any, policy: Any, seed: int | None = None, **reset_kw: Any) -> Any:
    """Roll ``policy(obs, info) -> action`` out in ``env`` until the episode ends.

    Returns:
        The recorded Episode (``env.unwrapped.episode``), with the wrappers' additions.
    """
    obs, info = env.reset(seed=seed, **reset_kw)
    if hasattr(policy, "reset"):
        policy.reset()
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        if terminated or truncated:
            return env.unwrapped.episode
