"""Learned policies in the loop (issue #19): DAgger, input features, temporal ensembling, stress."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("gymnasium")

import sim_tasks
import sim_tasks.envs as E
from failure_injectors.stress import (
    FRICTION_RANGE,
    MASS_RANGE,
    MassFriction,
    Stress,
    sample_physics,
)
from sim_tasks.policies import PolicyConfig, _targets, frame_features, train_policy
from sim_tasks.policies.dagger import _Mixture, in_sync, relabelled_rollout, train_dagger
from watchdog.core.errors import ConfigError

SIZE = (48, 64)
TASK = "conveyor_sorting"  # the shorter episodes


@pytest.fixture(scope="module")
def demos():
    return [sim_tasks.rollout(sim_tasks.make_scene(TASK), s, image_size=SIZE) for s in (1, 2)]


def _cfg(**kw):
    return PolicyConfig(TASK, **{"steps": 20, "hidden": 16, "batch": 32, **kw})


def _weights(p) -> np.ndarray:
    return np.concatenate([v.numpy().ravel() for v in p.net.state_dict().values()])


# ------------------------------------------------------------------ DAgger
def test_expert_relabels_its_own_rollout_with_its_actions(demos) -> None:
    """Driven by the expert, the relabelled chunks are the demonstration's own targets: the
    expert label of frame f comes from the same control step as ``actions[f]``."""
    env = E.WatchdogEnv(TASK, image_size=SIZE)
    ep, x, y = relabelled_rollout(env, E.ExpertPolicy(), 1, chunk=3)
    assert ep.digest() == demos[0].digest()
    t_s = np.arange(ep.T) / ep.fps
    np.testing.assert_array_equal(
        x, frame_features(ep.positions, ep.valid, ep.proprio, t_s, ep.image_size)
    )
    np.testing.assert_array_equal(y, _targets(np.asarray(ep.actions), 3).reshape(ep.T, -1))


def test_mixture_with_beta_one_is_the_expert(demos) -> None:
    pol = train_policy(demos, _cfg())
    env = E.WatchdogEnv(TASK, image_size=SIZE)
    mix = _Mixture(pol, 1.0, np.random.default_rng(0))
    ep, _, _ = relabelled_rollout(env, mix, 2, chunk=pol.config.chunk)
    assert ep.digest() == demos[1].digest()  # every frame driven by the expert: bit for bit
    mix0 = _Mixture(pol, 0.0, np.random.default_rng(0))
    ep0, _, _ = relabelled_rollout(env, mix0, 2, chunk=pol.config.chunk)
    assert ep0.digest() != demos[1].digest()


def test_in_sync_rules() -> None:
    def ph(name, obj="can", holding=None):
        return {"name": name, "obj": obj, "holding": holding}

    assert in_sync(ph("carry", holding="can")) and not in_sync(ph("carry"))
    assert not in_sync(ph("lift", holding="plastic"))  # carrying the wrong object
    assert in_sync(ph("descend")) and not in_sync(ph("approach", holding="plastic"))
    assert in_sync(ph("close")) and in_sync(ph("close", holding="can"))
    assert not in_sync(ph("close", holding="plastic"))
    assert in_sync(ph("release", holding="can")) and in_sync(ph("retreat"))
    assert in_sync(ph("home", obj=None)) and not in_sync(ph("done", obj=None, holding="can"))


def test_dagger_is_deterministic_and_aggregates(demos) -> None:
    def fit(seed: int):
        return train_dagger(demos, _cfg(seed=seed), iterations=1, rollouts=1)

    a, b, c = fit(0), fit(0), fit(1)
    assert np.array_equal(_weights(a), _weights(b)) and not np.array_equal(_weights(a), _weights(c))
    (it,) = a.record["dagger"]
    assert it["iteration"] == 1 and it["beta"] == 0.5 and it["rollouts"] == 1
    assert it["samples"] >= sum(ep.T for ep in demos) and a.record["samples"] == it["samples"]
    with pytest.raises(ConfigError, match="iterations"):
        train_dagger(demos, _cfg(), iterations=-1)
    with pytest.raises(ConfigError, match="beta"):
        train_dagger(demos, _cfg(), iterations=1, beta=1.5)


# ------------------------------------------------------------------ features and ensembling
def test_object_features_hide_the_hand(demos) -> None:
    ep = demos[0]
    t = 30
    f = frame_features(ep.positions[t], ep.valid[t], ep.proprio[t], 2.0, SIZE, "objects")
    C = ep.C
    assert f.shape == (3 * (C - 1) + 2,)
    pos, pr = ep.positions[t].copy(), ep.proprio[t].copy()
    pos[-1] += 7.0  # the gripper's track
    pr[:5] += 0.1  # palm pose and finger opening
    np.testing.assert_array_equal(f, frame_features(pos, ep.valid[t], pr, 2.0, SIZE, "objects"))
    pr[5] = 1.0 - pr[5]  # the holding flag is kept
    assert not np.array_equal(f, frame_features(pos, ep.valid[t], pr, 2.0, SIZE, "objects"))
    with pytest.raises(ConfigError, match="features"):
        frame_features(pos, ep.valid[t], pr, 2.0, SIZE, "pixels")
    full = frame_features(pos, ep.valid[t], pr, 2.0, SIZE)
    state = frame_features(pos, ep.valid[t], pr, 2.0, SIZE, "state")
    np.testing.assert_array_equal(state, full[:-1])  # "state": everything but the clock
    pol = train_policy(demos, _cfg(features="objects"))
    assert len(pol.stats["x_mean"]) == 3 * (C - 1) + 2


def test_temporal_ensembling_weights_the_overlapping_predictions(demos) -> None:
    pol = train_policy(demos, _cfg(chunk=3))
    chunks = [np.full((3, 5), 10.0 * k) + np.arange(3)[:, None] for k in range(5)]
    pol.config.ensemble = 0.0  # the plain mean of every stored chunk's next-frame prediction
    pol.reset()
    got = [pol._next_goal(c) for c in chunks]
    # frame k: chunk k's action 0 (10k), chunk k-1's action 1 (10(k-1) + 1), ...
    want = [np.mean([10.0 * (k - j) + j for j in range(min(k + 1, 3))]) for k in range(5)]
    np.testing.assert_allclose([g[0] for g in got], want)
    pol.config.ensemble = 1.0
    pol.reset()
    got = [pol._next_goal(c)[0] for c in chunks]
    w = np.exp(-np.arange(3.0))
    np.testing.assert_allclose(got[4], (w * [40.0, 31.0, 22.0]).sum() / w.sum())
    pol.config.ensemble = None  # off: the newest chunk's first action
    pol.reset()
    assert [pol._next_goal(c)[0] for c in chunks] == [10.0 * k for k in range(5)]
    pol.config.ensemble = -1.0
    with pytest.raises(ConfigError, match="ensemble"):
        pol.config.check()


def test_replan_executes_the_chunk_open_loop(demos) -> None:
    """replan = k: one prediction per k recorded frames, its actions executed in order."""
    pol = train_policy(demos, _cfg(chunk=4, replan=3))
    calls: list[int] = []

    def chunk(f: np.ndarray) -> np.ndarray:
        calls.append(len(calls))
        return np.full((4, 5), 0.02 * len(calls)) + 0.001 * np.arange(4)[:, None]

    pol.predict_chunk = chunk  # type: ignore[method-assign]
    env = E.WatchdogEnv(TASK, image_size=SIZE, max_frames=8)
    obs, info = env.reset(seed=1)
    pol.reset()
    goals = []
    while True:
        a = pol(obs, info)
        if info["recorded"]:
            goals.append(pol._goal.copy())
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    assert len(calls) == 3  # frames 0, 3, 6 (of the 7 acted on)
    want = [0.02 * (1 + i // 3) + 0.001 * (i % 3) for i in range(len(goals))]
    np.testing.assert_allclose([g[0] for g in goals], want)
    with pytest.raises(ConfigError, match="replan"):
        _cfg(chunk=4, replan=5).check()
    with pytest.raises(ConfigError, match="ensembling"):
        _cfg(chunk=4, replan=2, ensemble=0.5).check()


# ------------------------------------------------------------------ stress distribution
def test_physics_draw_is_deterministic_and_in_range() -> None:
    objs = ("plate", "fork", "knife", "glass")
    a, b, c = sample_physics(objs, 5), sample_physics(objs, 5), sample_physics(objs, 6)
    assert a == b and a != c and hash(a) == hash(b)  # hashable: the scene cache keys on it
    for o, m, f in a.scales:
        assert o in objs and MASS_RANGE[0] <= m <= MASS_RANGE[1]
        assert FRICTION_RANGE[0] <= f <= FRICTION_RANGE[1]


def test_mass_friction_edit_changes_the_compiled_model() -> None:
    from sim_tasks._gl import mujoco

    base = sim_tasks.make_scene("table_setting")
    edit = MassFriction((("fork", 2.0, 0.5),))
    sc = base.with_variation(sim_tasks.SceneVariation(edit=edit))
    m0, m1 = base.model, sc.model
    fork = mujoco.mj_name2id(m1, mujoco.mjtObj.mjOBJ_BODY, "fork")
    plate = mujoco.mj_name2id(m1, mujoco.mjtObj.mjOBJ_BODY, "plate")
    assert m1.body_mass[fork] == pytest.approx(2.0 * m0.body_mass[fork])
    assert m1.body_mass[plate] == m0.body_mass[plate]
    g = [i for i in range(m1.ngeom) if m1.geom_bodyid[i] == fork]
    np.testing.assert_allclose(m1.geom_friction[g, 0], 0.5 * m0.geom_friction[g, 0])
    assert (m1.geom_priority[g] == 1).all() and (m0.geom_priority[g] == 0).all()
    with pytest.raises(sim_tasks.SimError, match="no body 'spoon'"):
        base.with_variation(sim_tasks.SceneVariation(edit=MassFriction((("spoon", 1.0, 1.0),))))


def test_stress_env_applies_benign_and_physics_per_seed() -> None:
    env = Stress(E.WatchdogEnv("table_setting", image_size=SIZE, max_frames=40))
    ep = E.run_episode(env, E.ExpertPolicy(), seed=4)
    assert set(ep.benign) == {"distractor", "camera_shift", "lighting"}
    phys = sample_physics(("plate", "fork", "knife", "glass"), 4)
    assert ep.meta["stress"]["mass"] == {o: m for o, m, _ in phys.scales}
    again = E.run_episode(env, E.ExpertPolicy(), seed=4)
    other = E.run_episode(env, E.ExpertPolicy(), seed=5)
    assert again.digest() == ep.digest() != other.digest()
    plain = E.run_episode(E.WatchdogEnv("table_setting", image_size=SIZE, max_frames=40),
                          E.ExpertPolicy(), seed=4)  # fmt: skip
    assert not np.array_equal(plain.positions, ep.positions)  # the camera moved


def test_policy_cli_dagger_and_stress(tmp_path, capsys) -> None:
    from watchdog.cli import main
    from watchdog.io.dataset import write_split

    data = tmp_path / "demos"
    write_split(
        data / "train.h5", [sim_tasks.rollout(sim_tasks.make_scene(TASK), 3, image_size=SIZE)]
    )
    argv = ["policy", "train", "--task", TASK, "--data", str(data), "--out", str(tmp_path / "p")]
    argv += ["--steps", "5", "--hidden", "16", "--dagger", "1", "--dagger-rollouts", "1"]
    assert main([*argv, "--features", "objects"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert len(rec["dagger"]) == 1 and rec["samples"] > rec["dagger"][0]["samples"] // 2
    out = tmp_path / "r.json"
    ev = ["policy", "eval", "--policy", str(tmp_path / "p"), "--episodes", "1"]
    assert main([*ev, "--stress", "--ensemble", "0.5", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["distribution"] == "stress" and res["episodes"] == 1
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main([*ev, "--ensemble", "-2"])
    assert exc.value.code == 2
    assert "ensemble" in capsys.readouterr().err
