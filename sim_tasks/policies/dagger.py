"""DAgger for the behaviour-cloning policies: the scripted expert relabels what the policy visits.

Plain behaviour cloning only sees the expert's own states; in closed loop the policy's small
errors take it to states the demonstrations never show, and they compound (docs/gym.md,
*Measured*). DAgger (Ross et al., 2011) closes that gap: roll the current policy out, label
every visited frame with the expert's action there, aggregate with the demonstrations and
retrain. The environment runs the scripted controller alongside whoever acts, so
``info["expert_action"]`` is the expert's command at every step of a policy's rollout
(:class:`sim_tasks.envs.WatchdogEnv`). The controller is a phase machine that tracks the
objects' true poses (approach, descend, close follow the object; carry and lower go to the
plan's targets), so its command at a visited state is an absolute "be here now" target that
pulls a policy which drifted back onto the schedule; it does not replan a missed grasp (a
scripted expert's limit: its command then says "carry on", so those frames are dropped).

Iteration ``i`` (1 .. ``iterations``) rolls the current policy on ``rollouts`` fresh scene seeds
with the expert mixed in (at each recorded frame the expert drives the next frame's control
steps with probability ``beta ** i``, the usual decaying mixture), then retrains from scratch on
the demonstrations plus every relabelled rollout so far. A rollout's frames are kept up to the
first frame where the expert's schedule no longer matches the hand (:func:`in_sync`: the
expert carries an object the hand does not hold, or the hand holds one the expert is not
carrying), minus one chunk: past it, the expert's command is no correction. The labels of a rollout frame ``t`` are
the expert's commands for frames ``t + 1 .. t + chunk``, exactly as a demonstration's
``actions[t + 1 : t + 1 + chunk]`` (:func:`sim_tasks.policies._targets`).

With ``noise`` > 0 the expert's frames are disturbed DART-style (:class:`_Mixture`): the hand
is pushed off the expert's path by a drifting offset while the labels stay the clean expert
commands, so even ``beta = 1`` (the expert always drives, its schedule never desyncs) teaches
the policy to come back instead of copying where its hand is.

Scene seeds of the rollouts: ``DAGGER_SEED0 + 10_000 * seed + rollouts * (i - 1) + j``, away from
the evaluation (100000...) and natural-dataset (200000...) defaults. Everything is
deterministic from ``config.seed``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sim_tasks.mjcf import GRIPPER_FINGER_GAP, GRIPPER_MAX_STROKE
from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError

from . import (
    BCPolicy,
    PolicyConfig,
    _dataset,
    _targets,
    check_demos,
    fit_arrays,
    frame_features,
)

DAGGER_SEED0 = 300_000

__all__ = ["DAGGER_SEED0", "in_sync", "relabelled_rollout", "train_dagger"]


class _Mixture:
    """The policy, with the (noisy) expert driving whole frames with probability ``beta``.

    ``noise`` (metres): the expert's executed xyz is offset by a slowly drifting Gaussian
    (AR(1) per recorded frame, coefficient ``_NOISE_AR``, stationary std ``noise``; its yaw by
    ``_YAW_PER_M * noise`` rad): DART-style disturbances (Laskey et al., 2017), so the hand
    visits poses off the expert's path while the labels stay the expert's clean commands.
    """

    def __init__(
        self, policy: BCPolicy, beta: float, rng: np.random.Generator, noise: float = 0.0
    ) -> None:
        self.policy, self.beta, self.rng, self.noise = policy, beta, rng, noise
        self._expert = False
        self._off = np.zeros(4)

    def reset(self, seed: int = 0) -> None:
        self.policy.reset(seed)
        self._off = np.zeros(4)

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        if info["recorded"]:
            self._expert = bool(self.rng.random() < self.beta)
            if self.noise > 0:
                sd = self.noise * np.array([1.0, 1.0, 1.0, _YAW_PER_M])
                kick = self.rng.standard_normal(4) * sd * np.sqrt(1 - _NOISE_AR**2)
                self._off = _NOISE_AR * self._off + kick
        a = self.policy(obs, info)  # always called: it keeps its own receding-horizon state
        if not self._expert:
            return a
        e = np.asarray(info["expert_action"], np.float64).copy()
        e[:4] += self._off
        self.policy.set_command(e)  # its next interpolation starts from what was executed
        return e


_NOISE_AR = 0.9  # per recorded frame: the disturbance drifts over ~10 frames
_YAW_PER_M = 5.0  # rad of yaw noise per metre of position noise (2 cm -> 0.1 rad)


def relabelled_rollout(
    env: Any, policy: Any, seed: int, chunk: int, features: str = "full"
) -> tuple[Episode, np.ndarray, np.ndarray]:
    """Roll ``policy`` out on scene ``seed`` and label each recorded frame with the expert.

    Returns:
        The Episode, its raw features ``x`` and the expert's action chunks ``y``.

    Shapes:
        x (T, 3C + 7), y (T, chunk * 5); ``expert[f]`` (5,) is the expert's command for the
        control step that ends just before frame f, the same step a demonstration's
        ``actions[f]`` comes from.
    """
    if hasattr(policy, "reset"):
        policy.reset(int(seed))
    obs, info = env.reset(seed=int(seed))
    expert: dict[int, np.ndarray] = {}
    desync: int | None = None  # first frame the expert's schedule disagrees with the hand
    while True:
        a_exp = np.asarray(info["expert_action"], np.float64).copy()
        obs, _, term, trunc, nxt = env.step(policy(obs, info))
        if nxt["recorded"]:
            expert[int(nxt["frame"])] = a_exp
            if desync is None and not in_sync(nxt["phase"]):
                desync = int(nxt["frame"])
        info = nxt
        if term or trunc:
            break
    ep = env.unwrapped.episode
    acts = np.asarray(ep.actions, np.float64).copy()  # frame 0 (and any gap): what ran
    for f, a in expert.items():
        if f < ep.T:
            acts[f] = as_recorded(a)
    t_s = np.arange(ep.T) / ep.fps
    x = frame_features(ep.positions, ep.valid, ep.proprio, t_s, ep.image_size, features)
    y = _targets(acts, chunk).reshape(ep.T, -1)
    # keep frames whose labels (t + 1 .. t + chunk) all come from before the desync
    keep = ep.T if desync is None else max(0, desync - chunk)
    return ep, x[:keep], y[:keep]


def as_recorded(action: np.ndarray) -> np.ndarray:
    """(5,) a command as an Episode records it: the finger opening through the actuator's
    stroke range (``Gripper.command`` clips it, ``Gripper.action`` reports the clipped one), so
    a relabelled chunk is in the demonstrations' units (a closing command 0 is recorded 6 mm)."""
    out = np.array(action, np.float64, copy=True)
    stroke = min(max(0.5 * float(out[4]) - GRIPPER_FINGER_GAP, 0.0), GRIPPER_MAX_STROKE)
    out[4] = 2.0 * (GRIPPER_FINGER_GAP + stroke)
    return out


def in_sync(phase: Mapping[str, Any]) -> bool:
    """Whether the expert's schedule still describes the hand (``info["phase"]``).

    The scripted controller runs on its clock whatever the policy did: once the policy missed
    or lost a grasp (the expert is lifting, carrying or lowering an object the hand does not
    hold) or holds an object the expert is not carrying, the expert's command is no fix of the
    policy's state but a "carry on" (a carry of nothing to the target), and relabelling with it
    would teach exactly the failure. Such frames, and every frame after them, are left out.
    """
    name, obj, holding = phase["name"], phase["obj"], phase["holding"]
    if name in ("lift", "carry", "lower"):
        return bool(holding == obj)
    if name == "close":  # the weld engages as soon as both fingers touch
        return holding in (None, obj)
    if name in ("approach", "wait", "descend", "home", "done"):
        return holding is None
    return True  # release, retreat: the expert opens the hand either way


def check_dagger_options(iterations: Any, beta: float, noise: float) -> None:
    """One line for a bad DAgger option: iterations an int >= 0, beta in [0, 1], noise >= 0 m
    (shared by the scripted-expert DAgger here and the task-state one, ``policies.task``)."""
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
        raise ConfigError(f"dagger iterations must be an integer >= 0, got {iterations!r}")
    if not (0.0 <= beta <= 1.0):
        raise ConfigError(f"dagger beta must be in [0, 1], got {beta!r}")
    if not (np.isfinite(noise) and noise >= 0.0):
        raise ConfigError(f"dagger noise must be >= 0 metres, got {noise!r}")


def train_dagger(
    episodes: Sequence[Episode],
    config: PolicyConfig,
    *,
    iterations: int,
    rollouts: int = 20,
    beta: float = 0.5,
    noise: float = 0.0,
    data: str | None = None,
) -> BCPolicy:
    """BC on the demonstrations, then ``iterations`` rounds of DAgger (module docstring).

    Returns:
        The last policy; its ``record`` adds ``dagger`` (per iteration: beta, rollouts, their
        success rate and grasps, samples, seconds) to the BC record.
    """
    import sim_tasks.envs as envs  # gymnasium, only for rollouts

    check_dagger_options(iterations, beta, noise)
    eps = check_demos(episodes, config, data)
    t0 = time.perf_counter()
    x, y = _dataset(eps, config.chunk, config.features)
    xs, ys = [x], [y]
    policy = _fit(xs, ys, config, data, len(eps))
    env = envs.WatchdogEnv(config.task, image_size=config.image_size, fps=config.fps)
    rng = np.random.default_rng([config.seed, 19])
    log: list[dict[str, Any]] = []
    for i in range(1, iterations + 1):
        b = beta**i
        t1 = time.perf_counter()
        mix = _Mixture(policy, b, rng, noise)
        ok = grasps = 0
        for j in range(rollouts):
            s = DAGGER_SEED0 + 10_000 * config.seed + rollouts * (i - 1) + j
            ep, xr, yr = relabelled_rollout(env, mix, s, config.chunk, config.features)
            xs.append(xr)
            ys.append(yr)
            ok += bool(ep.meta["success"])
            grasps += sum(e["event"] == "grasp" for e in ep.meta["events"])
        policy = _fit(xs, ys, config, data, len(eps))
        log.append(
            {
                "iteration": i,
                "beta": b,
                "noise": noise,
                "rollouts": rollouts,
                "rollout_success": ok / max(rollouts, 1),
                "rollout_grasps": grasps / max(rollouts, 1),
                "samples": int(sum(len(v) for v in xs)),
                "seconds": time.perf_counter() - t1,
            }
        )
    env.close()
    policy.record["dagger"] = log
    policy.record["seconds"] = time.perf_counter() - t0
    return policy


def _fit(
    xs: list[np.ndarray], ys: list[np.ndarray], config: PolicyConfig, data: str | None, n: int
) -> BCPolicy:
    import torch

    x, y = np.concatenate(xs), np.concatenate(ys)
    net, stats, losses = fit_arrays(x, y, config)
    record = {
        "data": data,
        "demos": n,
        "samples": len(x),
        "final_loss": float(np.mean(losses[-50:])),
        "torch_threads": torch.get_num_threads(),
    }
    return BCPolicy(config, net, stats, record)
