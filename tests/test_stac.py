"""STAC, Sentinel's action-consistency score of a flow policy (issue #19 item 7)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

pytest.importorskip("torch")
pytest.importorskip("gymnasium")

import sim_tasks
from sim_tasks.policies import PolicyConfig, train_policy
from sim_tasks.policies.stac import STAC, rbf_mmd2
from watchdog.core.errors import ConfigError

SIZE = (48, 64)


def test_mmd_by_hand_on_a_tiny_case() -> None:
    """x = {0, 1}, y = {0}, h = 1: (1 + e^-1/2)/2 + 1 - 2 (1 + e^-1/2)/2 = (1 - e^-1/2) / 2."""
    got = rbf_mmd2(np.array([[0.0], [1.0]]), np.array([[0.0]]), 1.0)
    assert got == pytest.approx((1.0 - math.exp(-0.5)) / 2.0, rel=1e-12)
    # 2-D, h = 2: x = {(0,0)}, y = {(1,1), (3,0)}: kxx = 1, kyy = (2 + 2 e^{-5/8}) / 4,
    # kxy = (e^{-2/8} + e^{-9/8}) / 2
    want = 1 + (2 + 2 * math.exp(-5 / 8)) / 4 - (math.exp(-2 / 8) + math.exp(-9 / 8))
    got = rbf_mmd2(np.zeros((1, 2)), np.array([[1.0, 1.0], [3.0, 0.0]]), 2.0)
    assert got == pytest.approx(want, rel=1e-12)


def _loop_mmd(x: np.ndarray, y: np.ndarray, h: float) -> float:
    def k(a: np.ndarray, b: np.ndarray) -> float:
        return math.exp(-float(np.sum((a - b) ** 2)) / (2 * h * h))

    kxx = np.mean([k(a, b) for a in x for b in x])
    kyy = np.mean([k(a, b) for a in y for b in y])
    kxy = np.mean([k(a, b) for a in x for b in y])
    return float(kxx + kyy - 2 * kxy)


_pts = arrays(np.float64, st.tuples(st.integers(1, 5), st.just(3)), elements=st.floats(-3, 3))


@settings(max_examples=40, deadline=None)
@given(_pts, _pts, st.floats(0.1, 5.0))
def test_mmd_equals_the_double_loop_and_is_a_distance(x, y, h) -> None:
    got = rbf_mmd2(x, y, h)
    assert got == pytest.approx(_loop_mmd(x, y, h), abs=1e-10)
    assert got >= -1e-12  # the biased statistic is a squared RKHS norm
    assert got == pytest.approx(rbf_mmd2(y, x, h), abs=1e-12)
    assert rbf_mmd2(x, x, h) == pytest.approx(0.0, abs=1e-12)


@pytest.fixture(scope="module")
def flow_and_episode():
    demos = [
        sim_tasks.rollout(
            sim_tasks.make_scene("conveyor_sorting"), s, image_size=SIZE, max_frames=60
        )
        for s in (1, 2)
    ]
    cfg = PolicyConfig("conveyor_sorting", kind="flow", steps=30, hidden=32, batch=64)
    return train_policy(demos, cfg), demos


def test_stac_score_is_the_mmd_of_the_overlapping_chunks(flow_and_episode) -> None:
    pol, demos = flow_and_episode
    stac = STAC(pol, n_samples=6, seed=3).fit(demos[:1])
    assert stac.bandwidth_ > 0
    ep = demos[1]
    s = stac.score(ep)
    assert s.shape == (ep.T,) and s[0] == 0.0 and np.isfinite(s).all() and (s[1:] > 0).any()
    ch = stac.chunks(ep)  # (T, K, chunk, 5)
    assert ch.shape == (ep.T, 6, pol.config.chunk, 5)
    for t in (1, 7, ep.T - 1):
        want = _loop_mmd(
            ch[t - 1, :, 1:].reshape(6, -1), ch[t, :, :-1].reshape(6, -1), stac.bandwidth_
        )
        assert s[t] == pytest.approx(want, rel=1e-9, abs=1e-12)
    # the chunks are the policy's own sampler: with the same noise (row 0, sample 0 of the
    # frame-by-frame draw) predict_chunk gives the same chunk, in world units
    from sim_tasks.policies import frame_features

    f0 = frame_features(ep.positions[0], ep.valid[0], ep.proprio[0], 0.0, ep.image_size)
    pol._rng = np.random.default_rng(3)
    want0 = ch[0, 0] * pol.stats["y_std"] + pol.stats["y_mean"]
    np.testing.assert_allclose(pol.predict_chunk(f0), want0, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(s, STAC(pol, n_samples=6, seed=3).fit(demos[:1]).score(ep))
    assert not np.array_equal(s, STAC(pol, n_samples=6, seed=4).fit(demos[:1]).score(ep))


def test_stac_is_causal(flow_and_episode) -> None:
    pol, demos = flow_and_episode
    stac = STAC(pol, n_samples=4, bandwidth=0.5).fit([])
    ep = demos[0]
    full = stac.score(ep)
    for t in (1, 10, 33):
        np.testing.assert_allclose(stac.score(ep.prefix(t + 1)), full[: t + 1])


def test_stac_refuses_what_it_cannot_score(flow_and_episode) -> None:
    pol, demos = flow_and_episode
    mlp = train_policy(
        demos, PolicyConfig("conveyor_sorting", kind="mlp", steps=2, hidden=8, batch=16)
    )
    with pytest.raises(ConfigError, match="generative policy"):
        STAC(mlp).fit(demos)
    with pytest.raises(ConfigError, match="n_samples"):
        STAC(pol, n_samples=1).fit(demos)
    with pytest.raises(ConfigError, match="bandwidth"):
        STAC(pol, bandwidth=-1.0).fit(demos)
    with pytest.raises(ConfigError, match="fit"):
        STAC(pol).score(demos[0])


def test_natural_vs_injected_script_end_to_end(tmp_path, flow_and_episode) -> None:
    """The benchmark script on a tiny injected dataset and two natural rollouts of the flow
    policy: both sets share the negatives, STAC is scored, the correlation is Spearman's."""
    import importlib.util
    import json
    from pathlib import Path

    from scipy.stats import spearmanr

    from failure_injectors.generate import generate_dataset
    from sim_tasks.policies import generate_natural

    data = tmp_path / "D"
    with pytest.warns(UserWarning, match="n_calib"):  # alpha 0.5 below needs only 1
        generate_dataset(
            "conveyor_sorting", data, seed=2, n_train=2, n_calib=2, n_test_per_mode=1,
            failures=["drop", "wrong_bin"], benign=["lighting"], image_size=SIZE,
        )  # fmt: skip
    pol, _ = flow_and_episode
    nat = tmp_path / "N"
    generate_natural(pol, nat, [5, 6])
    script = Path(__file__).parents[1] / "scripts" / "natural_vs_injected.py"
    spec = importlib.util.spec_from_file_location("natural_vs_injected", script)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    pol.save(tmp_path / "P")
    out = tmp_path / "r.json"
    argv = ["--data", str(data), "--natural", str(nat), "--policy", str(tmp_path / "P")]
    argv += ["--detectors", "tpc,tpc-time,soft-dtw", "--alpha", "0.5", "--out", str(out)]
    assert mod.main(argv) == 0
    res = json.loads(out.read_text())
    negatives = 2  # the nominal and the lighting test episodes
    assert res["sizes"] == {"injected": negatives + 2, "natural": negatives + 2}
    assert set(res["results"]) == {"tpc", "tpc-time", "soft-dtw", "stac"}
    for r in res["results"].values():
        assert set(r) >= {"threshold", "injected", "natural", "fit_seconds"}
        assert 0.0 <= r["injected"]["aupr"] <= 1.0
    names = ["tpc", "tpc-time", "soft-dtw"]
    a = [res["results"][n]["injected"]["aupr"] for n in names]
    b = [res["results"][n]["natural"]["aupr"] for n in names]
    if np.isfinite(res["spearman"]["aupr"]["rho"]):
        assert res["spearman"]["aupr"]["rho"] == pytest.approx(spearmanr(a, b).statistic)
    assert mod.main(["--data", str(tmp_path / "nope"), "--natural", str(nat)]) == 1
