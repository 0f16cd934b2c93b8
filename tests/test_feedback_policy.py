"""The state-feedback expert and task-state policies (issue #19): recovery, labels, DAgger."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("gymnasium")

import sim_tasks
import sim_tasks.envs as E
from sim_tasks.policies import PolicyConfig, evaluate_policy, frame_features
from sim_tasks.policies.feedback import FEATURE_DIM, FeedbackExpert, next_task, task_features
from sim_tasks.policies.task import rollout_task, train_task_policy
from watchdog.core.errors import ConfigError

SIZE = (48, 64)


def _run(env, policy, seed, disturb=None):
    """Roll ``policy`` out; ``disturb(step, info, action) -> action`` may override a command."""
    policy.reset(seed)
    obs, info = env.reset(seed=seed)
    k = 0
    while True:
        a = policy(obs, info)
        if disturb is not None:
            a = disturb(k, info, a)
        obs, _, term, trunc, info = env.step(a)
        k += 1
        if term or trunc:
            return env.unwrapped.episode


def test_feedback_expert_recovers_from_a_drop_mid_carry() -> None:
    """The plate is let go halfway through its carry (a forced opening command): the scripted
    expert would carry on with nothing in hand; the feedback expert picks the plate up again
    from where it fell and still sets the whole table, in order."""
    env = E.WatchdogEnv("table_setting", image_size=SIZE)
    ex = FeedbackExpert(env)
    state = {"dropped_at": None}

    def drop(k, info, a):
        g = env.unwrapped.scene.gripper
        if state["dropped_at"] is None and g.holding == "plate" and g.position[2] > 0.15:
            state["dropped_at"] = k
        if state["dropped_at"] is not None and k - state["dropped_at"] < 6:
            a = a.copy()
            a[4] = 0.14  # open: the weld lets go, the plate falls off its path
        return a

    ep = _run(env, ex, 3, drop)
    grasps = [e["obj"] for e in ep.meta["events"] if e["event"] == "grasp"]
    assert state["dropped_at"] is not None
    assert grasps[:2] == ["plate", "plate"]  # picked again after the drop
    assert ep.meta["success"], ep.meta["success_breakdown"]


def test_feedback_expert_succeeds_from_a_displaced_start() -> None:
    """The hand is first pushed 12 cm off home and turned (1 s of foreign commands); the
    feedback expert then sorts both items (the state, not a clock, tells it what to do)."""
    env = E.WatchdogEnv("conveyor_sorting", image_size=SIZE)
    ex = FeedbackExpert(env)

    def push(k, info, a):
        if k < 60:
            return np.array([0.15, 0.0, 0.2, 0.8, 0.0])
        return a

    ep = _run(env, ex, 5, push)
    assert ep.meta["success"], ep.meta["success_breakdown"]


def test_next_task_and_task_features() -> None:
    env = E.WatchdogEnv("table_setting", image_size=SIZE)
    _, info = env.reset(seed=1)
    sim = env.unwrapped.sim
    plan = sim.plan
    bd = dict.fromkeys(plan.objects, False)
    assert next_task(plan, bd) == 0
    assert next_task(plan, {**bd, "plate": True}) == 1
    assert next_task(plan, dict.fromkeys(plan.objects, True)) is None
    f = task_features(sim.scene, plan, info["success_breakdown"])
    assert f.shape == (FEATURE_DIM,)
    hand = np.array(sim.scene.gripper.position)
    np.testing.assert_allclose(f[3:6], sim.scene.body_pos("plate") - hand)  # next: the plate
    np.testing.assert_allclose(f[11:14], np.array(plan.tasks[0].target) - hand)
    g = task_features(sim.scene, plan, {**bd, "plate": True})
    np.testing.assert_allclose(g[3:6], sim.scene.body_pos("fork") - hand)  # then the fork
    with pytest.raises(ConfigError, match="task features come from the simulator"):
        frame_features(np.zeros((5, 2)), np.ones(5), np.zeros(6), 0.0, SIZE, "task")


def test_rollout_labels_are_the_expert_commands_relative_to_the_hand() -> None:
    """Expert-driven and noise-free, the labelled rollout is the expert's own episode; the
    label of step t is the expert's commands at t, t + 1 minus the hand's pose (x, y, z, yaw)
    at t, the finger opening absolute."""
    env = E.WatchdogEnv("conveyor_sorting", image_size=SIZE)
    ep, x, y, st = rollout_task(env, FeedbackExpert(env), 2, chunk=2)
    assert st["success"] and st["grasps"] == 2
    cmds, poses = [], []
    ex = FeedbackExpert(env)

    def record(k, info, a):
        g = env.unwrapped.scene.gripper
        cmds.append(a.copy())
        poses.append(np.array([*g.position, g.yaw]))
        return a

    ep2 = _run(env, ex, 2, record)
    assert ep.digest() == ep2.digest()
    c, pz = np.stack(cmds), np.stack(poses)
    assert x.shape == (len(c), FEATURE_DIM) and y.shape == (len(c), 10)
    np.testing.assert_allclose(y[:, :4], c[:, :4] - pz, atol=1e-12)
    np.testing.assert_array_equal(y[:, 4], c[:, 4])
    np.testing.assert_allclose(y[:-1, 5:9], c[1:, :4] - pz[:-1], atol=1e-12)
    assert np.all(np.linalg.norm(y[:, :3], axis=1) <= 0.02 + 1e-9)  # the expert's step limit


@pytest.mark.slow
def test_task_dagger_is_deterministic_and_aggregates() -> None:
    """A tiny BC + 1 DAgger round on 2 conveyor scenes: same seed, same weights; the round adds
    the rollout's labelled control steps to the demonstrations; the policy runs in the loop."""
    sc = sim_tasks.make_scene("conveyor_sorting")
    demos = [sim_tasks.rollout(sc, s, image_size=SIZE, max_frames=2) for s in (1, 2)]
    cfg: dict[str, Any] = {"steps": 60, "hidden": 32, "batch": 128, "features": "task"}
    bc = train_task_policy(demos, PolicyConfig("conveyor_sorting", **cfg))
    runs = [
        train_task_policy(demos, PolicyConfig("conveyor_sorting", **cfg), iterations=1, rollouts=1)
        for _ in range(2)
    ]
    w = [np.concatenate([v.numpy().ravel() for v in p.net.state_dict().values()]) for p in runs]
    np.testing.assert_array_equal(w[0], w[1])
    da = runs[0]
    assert da.record["demo_expert_success"] == 1.0 == bc.record["demo_expert_success"]
    (it,) = da.record["dagger"]
    assert it["beta"] == 0.5 and it["samples"] == da.record["samples"] > bc.record["samples"]
    assert da.record["fit_samples"] > da.record["samples"]  # the releases repeated
    res = evaluate_policy(da, "conveyor_sorting", [7], image_size=SIZE, fps=30.0)
    assert res["episodes"] == 1  # runs in the loop (bound to the env by evaluate_policy)
