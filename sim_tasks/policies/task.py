"""Task-state policies (``features="task"``): BC and DAgger from the state-feedback expert.

The perception-only policies of :mod:`sim_tasks.policies` see centroid tracks and the hand;
they cannot tell which object is next, where it goes (the table's targets are a layout around
a plate place that is not in the scene) or how a fork is turned, and their clock-driven expert
stops being a teacher once they lag (docs/gym.md). A task-state policy observes
:func:`sim_tasks.policies.feedback.task_features` instead: privileged simulator state in the
hand's frame (the next object's pose and velocity, its target, the turn it still needs, what
the hand holds, the task check's progress), i.e. a goal-conditioned low-level policy. It acts
at the control rate (60 Hz, every env step) and predicts the next ``chunk`` commands *relative
to the hand's pose when predicting* (xyz and yaw offsets; the finger opening absolute), so it
cannot copy the hand (the copycat shortcut) and a relative error does not become a drift.

Training (:func:`train_task_policy`):

1. **Demonstrations**: the :class:`~sim_tasks.policies.feedback.FeedbackExpert` re-runs the
   dataset's nominal train episodes (same scene seeds, so the same scenes), labelling every
   control step with its command; with ``noise`` > 0 the executed command is disturbed
   DART-style (an AR(1) offset, std ``noise`` metres, ``5 noise`` rad on yaw) while the label
   stays the expert's clean command, which is a correction from the disturbed state because
   the expert is state feedback;
2. **DAgger** (``iterations``): roll the current policy out on fresh seeds with the expert
   driving whole frames with probability ``beta ** i``, label every visited control step with
   the expert's command there (no desync rule needed: the expert re-plans from the state, a
   missed grasp included), aggregate, retrain from scratch.

Every fit repeats the "open now" samples :data:`RELEASE_REPEAT` times (the weld lets go at
the first opening command: one control step per object, which plain regression ignores).

Labels of step ``t``: the expert's commands at steps ``t .. t + chunk - 1`` of the visited
trajectory, minus the hand's pose at ``t``. Everything is deterministic from ``config.seed``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, DatasetError

from . import BCPolicy, PolicyConfig, check_demos, fit_arrays
from .dagger import check_dagger_options
from .feedback import FeedbackExpert, task_features

TASK_DAGGER_SEED0 = 300_000  # as dagger.DAGGER_SEED0: away from eval (100000) and natural (200000)
_NOISE_AR = 0.98  # per control step: the disturbance drifts over ~50 steps (~0.8 s)
_YAW_PER_M = 5.0

__all__ = ["act_task", "rollout_task", "train_task_policy"]


def _sim(env: Any) -> Any:
    from ..envs.env import unwrapped_env

    sim = unwrapped_env(env).sim
    if sim is None:
        raise ConfigError("task policy: reset the environment first")
    return sim


def _pose(scene: Any) -> np.ndarray:
    """(4,) hand x, y, z, yaw."""
    g = scene.gripper
    return np.array([*g.position, g.yaw], dtype=np.float64)


def act_task(policy: BCPolicy, info: dict[str, Any]) -> np.ndarray:
    """(5,) a task-state policy's command for this control step (``policy(obs, info)``).

    Predicts a chunk every ``replan`` control steps from the task features and executes it
    relative to the hand's pose at the prediction.
    """
    if policy.env is None:
        raise ConfigError(
            "a features='task' policy reads the simulator: call policy.bind(env) first"
        )
    sim = _sim(policy.env)
    if policy._plan is None or policy._age + 1 >= policy.config.replan:
        x = task_features(sim.scene, sim.plan, info["success_breakdown"])
        chunk = policy.predict_chunk(x)
        # the finger command is binary in the expert (0: close, else the task's open width,
        # feature 17): a regressed value in between is snapped to close below half the width
        # (a binary gripper decision), so a hesitant 0.02 still closes on the fork
        chunk[:, 4] = np.where(chunk[:, 4] < 0.5 * x[17], 0.0, np.maximum(chunk[:, 4], 0.0))
        policy._plan, policy._age = chunk, 0
        policy._anchor = _pose(sim.scene)
    else:
        policy._age += 1
    rel = policy._plan[policy._age]
    a = policy._anchor + rel[:4]
    return np.array([*a, rel[4]])


def rollout_task(
    env: Any,
    expert: FeedbackExpert,
    seed: int,
    chunk: int,
    *,
    policy: BCPolicy | None = None,
    beta: float = 1.0,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
    stop_when_done: bool = False,
) -> tuple[Episode | None, np.ndarray, np.ndarray, dict[str, Any]]:
    """One rollout labelled by the feedback expert at every control step.

    Args:
        policy: The learner (None: the expert drives every step).
        beta: Probability that the expert drives a recorded frame's control steps.
        noise: DART disturbance of the expert's executed commands, metres.
        rng: Mixture and noise draws (needed when ``policy`` or ``noise`` is set).
        stop_when_done: Stop as soon as every object passes the task check and the hand is
            empty and back at hover height (training data: the rest of the schedule is the
            hand waiting at home); the Episode is then None.

    Returns:
        The Episode (None when stopped early), the features ``x`` (S, F) and labels ``y``
        (S, chunk * 5) of its S control steps (module docstring), and ``{"success",
        "grasps"}``.
    """
    if (policy is not None or noise > 0) and rng is None:
        raise ConfigError("rollout_task: a mixture or noise needs an rng")
    expert.bind(env).reset(int(seed))
    if policy is not None:
        policy.bind(env).reset(int(seed))
    obs, info = env.reset(seed=int(seed))
    xs, cmds, poses = [], [], []
    off = np.zeros(4)
    use_expert = True
    sd = noise * np.array([1.0, 1.0, 1.0, _YAW_PER_M]) * np.sqrt(1 - _NOISE_AR**2)
    ep = None
    grasps = 0
    while True:
        sim = _sim(env)
        g = sim.scene.gripper
        if (
            stop_when_done
            and info["success"]
            and g.holding is None
            and g.position[2] > sim.plan.hover_height - 0.03
        ):
            success = True
            break
        xs.append(task_features(sim.scene, sim.plan, info["success_breakdown"]))
        poses.append(_pose(sim.scene))
        e = expert(obs, info)
        cmds.append(e)
        if policy is not None and info["recorded"]:
            assert rng is not None
            use_expert = bool(rng.random() < beta)
        if noise > 0:
            assert rng is not None
            off = _NOISE_AR * off + rng.standard_normal(4) * sd
        if use_expert or policy is None:
            a = e.copy()
            a[:4] += off
            if policy is not None:
                policy._plan = None  # re-plan when it takes over again
        else:
            a = policy(obs, info)
        held = g.holding
        obs, _, term, trunc, info = env.step(a)
        grasps += int(held is None and g.holding is not None)
        if term or trunc:
            ep = env.unwrapped.episode
            success = bool(ep.meta["success"])
            break
    x, c, pz = np.stack(xs), np.stack(cmds), np.stack(poses)
    S = len(x)
    idx = np.minimum(np.arange(S)[:, None] + np.arange(chunk)[None], S - 1)  # (S, chunk)
    y = c[idx]  # (S, chunk, 5)
    y[..., :4] -= pz[:, None, :]
    return ep, x, y.reshape(S, -1), {"success": success, "grasps": grasps}


# worker processes: one environment each, kept between jobs
_WORKER_ENV: dict[tuple[Any, ...], tuple[Any, FeedbackExpert]] = {}


def _job(args: tuple[Any, ...]) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """One training rollout (in this process or a worker): (x, y, stats)."""
    import sim_tasks.envs as envs

    key, seed, chunk, policy, beta, noise, rng_key = args
    if key not in _WORKER_ENV:
        task, embodiment, size, fps = key
        env = envs.WatchdogEnv(task, embodiment=embodiment, image_size=size, fps=fps)
        _WORKER_ENV[key] = (env, FeedbackExpert(env))
    env, expert = _WORKER_ENV[key]
    rng = np.random.default_rng(rng_key)
    _, x, y, st = rollout_task(
        env, expert, seed, chunk, policy=policy, beta=beta, noise=noise, rng=rng,
        stop_when_done=True,
    )  # fmt: skip
    if policy is not None:
        policy.env = None
    return x, y, st


def _collect(jobs: list[tuple[Any, ...]], workers: int) -> list[Any]:
    """Run rollout jobs, in order (results do not depend on ``workers``: each job has its own
    rng, drawn from the policy seed and the scene seed)."""
    if workers <= 1 or len(jobs) <= 1:
        return [_job(j) for j in jobs]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=mp.get_context("fork")) as ex:
        return list(ex.map(_job, jobs))


def train_task_policy(
    episodes: Sequence[Episode],
    config: PolicyConfig,
    *,
    iterations: int = 0,
    rollouts: int = 20,
    beta: float = 0.5,
    noise: float = 0.0,
    data: str | None = None,
    workers: int = 1,
) -> BCPolicy:
    """BC on the feedback expert's runs of the demonstrations' scenes, then DAgger.

    Returns:
        The last policy; ``record`` holds the demonstrations' expert success, samples,
        seconds and, per DAgger iteration, the rollouts' success, grasps and samples.
    """
    if config.features != "task":
        raise ConfigError(f"train_task_policy: features must be 'task', got {config.features!r}")
    check_dagger_options(iterations, beta, noise)
    eps = check_demos(episodes, config, data)
    if any(ep.seed is None for ep in eps):
        raise DatasetError(f"{data or 'episodes'}: a demonstration has no scene seed to re-run")
    t0 = time.perf_counter()
    embodiment = str(eps[0].meta.get("embodiment", "gripper"))
    key = (config.task, embodiment, tuple(config.image_size), config.fps)
    jobs: list[tuple[Any, ...]] = [
        (key, ep.seed, config.chunk, None, 1.0, noise, [config.seed, 23, ep.seed]) for ep in eps
    ]
    out = _collect(jobs, workers)
    xs, ys = [o[0] for o in out], [o[1] for o in out]
    ok = sum(o[2]["success"] for o in out)
    demo_s = time.perf_counter() - t0
    policy = _fit(xs, ys, config, data, len(eps))
    log: list[dict[str, Any]] = []
    for i in range(1, iterations + 1):
        t1 = time.perf_counter()
        b = beta**i
        seeds = [
            TASK_DAGGER_SEED0 + 10_000 * config.seed + rollouts * (i - 1) + j
            for j in range(rollouts)
        ]
        jobs = [(key, s, config.chunk, policy, b, noise, [config.seed, 29, s]) for s in seeds]
        out = _collect(jobs, workers)
        xs += [o[0] for o in out]
        ys += [o[1] for o in out]
        policy = _fit(xs, ys, config, data, len(eps))
        log.append(
            {
                "iteration": i,
                "beta": b,
                "rollouts": rollouts,
                "rollout_success": sum(o[2]["success"] for o in out) / max(rollouts, 1),
                "rollout_grasps": sum(o[2]["grasps"] for o in out) / max(rollouts, 1),
                "samples": int(sum(len(v) for v in xs)),
                "seconds": time.perf_counter() - t1,
            }
        )
    policy.record.update(
        {
            "expert": "feedback",
            "demo_expert_success": ok / len(eps),
            "demo_seconds": demo_s,
            "noise": noise,
            "workers": workers,
            "dagger": log,
            "seconds": time.perf_counter() - t0,
        }
    )
    return policy


RELEASE_REPEAT = 10  # copies of each "open now" sample (module docstring)


def _oversample_releases(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Repeat the samples whose label opens a hand that holds an object.

    The weld lets go at the first opening command, so "open now" is one control step per
    object among ~700 of an episode; plain regression never learns it (measured: a policy
    that carries the plate onto its place and holds it there for the rest of the episode).
    Shapes: x (N, F) with the holding flag at column 1, y (N, chunk * 5).
    """
    release = (x[:, 1] > 0.5) & (y[:, 4] >= 0.01)
    if not release.any():
        return x, y
    idx = np.concatenate(
        [np.arange(len(x)), np.repeat(np.flatnonzero(release), RELEASE_REPEAT - 1)]
    )
    return x[idx], y[idx]


def _fit(
    xs: list[np.ndarray], ys: list[np.ndarray], config: PolicyConfig, data: str | None, n: int
) -> BCPolicy:
    import torch

    x, y = np.concatenate(xs), np.concatenate(ys)
    n_samples = len(x)
    x, y = _oversample_releases(x, y)
    t0 = time.perf_counter()
    net, stats, losses = fit_arrays(x, y, config)
    record = {
        "data": data,
        "demos": n,
        "samples": n_samples,
        "fit_samples": len(x),  # with the repeated releases
        "fit_seconds": time.perf_counter() - t0,
        "final_loss": float(np.mean(losses[-50:])),
        "torch_threads": torch.get_num_threads(),
    }
    return BCPolicy(config, net, stats, record)
