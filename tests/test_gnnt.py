"""GnnT and its ablations: the detector contract, overfitting, configs, checkpoints, score."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from conftest import check_frame_options
from hypothesis import given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")
pytest.importorskip("torch_geometric")
pytest.importorskip("zuko")

from watchdog.core.episode import Episode, forward_fill  # noqa: E402
from watchdog.core.errors import ConfigError, DatasetError, EntityMismatchError  # noqa: E402
from watchdog.core.graph import edge_set  # noqa: E402
from watchdog.detectors.base import check_detector, gap_variants  # noqa: E402
from watchdog.detectors.gnnt.detector import (  # noqa: E402
    PRESETS,
    GnnT,
    GnnTConfig,
    GnnTFlow,
    GnnTGnnOnly,
    GnnTMLP,
    GnnTRandomEdges,
    GnnTTrajectory,
    GnnTTransformerOnly,
    prediction_scores,
)
from watchdog.detectors.gnnt.model import GnnTNet  # noqa: E402
from watchdog.detectors.registry import make_detector  # noqa: E402
from watchdog.detectors.torch_detector import pick_device  # noqa: E402
from watchdog.detectors.windows import (  # noqa: E402
    FrameRing,
    build_windows,
    split_episodes,
    window_frame_index,
)
from watchdog.testing.toy import toy_dataset  # noqa: E402

VARIANTS = [
    GnnT,
    GnnTTrajectory,
    GnnTTransformerOnly,
    GnnTGnnOnly,
    GnnTMLP,
    GnnTRandomEdges,
    GnnTFlow,
]

# The torch models score all windows of an episode stacked in one batch, the stream one window
# at a time and a prefix in a smaller batch: float32 matmuls reassociate with the batch shape,
# so these agree to ~1e-7 relative, not bit for bit. Everything else (causality, determinism,
# save/load) holds exactly; 1e-5 / 1e-6 is far below any score difference that matters.
RTOL, ATOL = 1e-5, 1e-6


def _with_gap(ep: Episode, entity: int, start: int, stop: int) -> Episode:
    """``ep`` with one entity unobserved over [start, stop) (forward-filled, as the tracker)."""
    valid = ep.valid.copy()
    valid[start:stop, entity] = False
    pos = ep.positions.copy()
    pos[start:stop, entity] = np.nan
    return ep.replace(
        positions=forward_fill(pos, valid), valid=valid, episode_id=ep.episode_id + "-gap"
    )


@pytest.fixture(scope="module")
def data() -> tuple[list[Episode], list[Episode]]:
    nom, fail = toy_dataset(5, 2, seed=11)
    tests = [fail[0], _with_gap(nom[4], 0, 5, 30), fail[1]]
    return nom[:4], tests


@pytest.mark.parametrize("cls", VARIANTS, ids=lambda c: c.name)
def test_check_detector(cls, data, tmp_path):
    train, tests = data
    check_detector(
        cls(preset="tiny", progress=False),
        train,
        test_episodes=tests,
        tmp_dir=tmp_path,
        rtol=RTOL,
        atol=ATOL,
    )


def test_overfits_a_tiny_batch():
    """One short episode, one batch per epoch, no noise: the loss falls at least 10×."""
    (ep,), _ = toy_dataset(1, 0, seed=5)
    det = GnnT(
        preset="tiny",
        config={"batch_size": 512, "noise_std": 0.0, "val_fraction": 0.0, "lr": 3e-3},
        epochs=150,
        progress=False,
    ).fit([ep])
    losses = [h["train_loss"] for h in det.history_]
    assert losses[-1] <= losses[0] / 10, (losses[0], losses[-1])


def test_variants_are_config_switches():
    assert GnnT(preset="tiny").resolved_config().spatial == "gat"
    traj = GnnTTrajectory(preset="tiny").resolved_config()
    assert (traj.spatial, traj.pos_enc, traj.lambda_edge) == ("linear", ("time",), 0.0)
    assert GnnTGnnOnly().resolved_config().temporal == "mlp"
    assert GnnTMLP().resolved_config().spatial == "raw"
    rnd = GnnTRandomEdges().resolved_config()
    assert (rnd.edges, rnd.edge_features) == ("random", False)
    assert GnnTFlow().resolved_config().head == "flow"
    # paper preset = Table 6
    p = GnnT().resolved_config()
    assert (p.window, p.horizon, p.hidden, p.gat_layers, p.gat_heads) == (20, 15, 128, 2, 8)
    assert (p.transformer_layers, p.transformer_heads, p.lr, p.weight_decay) == (4, 8, 1e-3, 1e-4)
    assert (p.batch_size, p.epochs, p.class_dim, p.noise_std) == (256, 100, 16, 0.01)
    # user config wins over the variant; epochs over everything
    c = GnnTTrajectory(preset="cpu", config={"lambda_edge": 0.5}, epochs=3).resolved_config()
    assert (c.lambda_edge, c.epochs) == (0.5, 3)


def test_registry_presets_and_params():
    det = make_detector("gnnt-gnn-only", preset="cpu", seed=3)
    assert isinstance(det, GnnTGnnOnly) and det.get_params()["preset"] == "cpu"
    json.dumps(det.get_params())  # plain JSON
    assert det.clone().get_params() == det.get_params()


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        ({"preset": "huge"}, "unknown preset"),
        ({"config": {"hiden": 3}}, "unknown config keys"),
        ({"config": {"spatial": "cnn"}}, "spatial must be one of"),
        ({"config": {"hidden": 30, "gat_heads": 8}}, "not divisible"),
        ({"config": {"spatial": "raw"}}, "scene-mlp"),
        ({"config": {"window": 0}}, "positive integer"),
    ],
)
def test_bad_configs(kwargs, msg):
    with pytest.raises(ConfigError, match=msg):
        GnnT(**kwargs).resolved_config()


def test_no_global_rng_leak_and_seed_matters(data):
    train, tests = data
    torch.manual_seed(123)
    np.random.seed(7)  # noqa: NPY002 (the legacy global RNG is what must not be touched)
    before = torch.random.get_rng_state()
    np_before = np.random.get_state()[1].copy()  # noqa: NPY002
    a = GnnT(preset="tiny", progress=False, seed=0).fit(train)
    assert torch.equal(torch.random.get_rng_state(), before)
    assert np.array_equal(np.random.get_state()[1], np_before)  # noqa: NPY002
    assert not torch.are_deterministic_algorithms_enabled()
    b = GnnT(preset="tiny", progress=False, seed=1).fit(train)
    assert not np.allclose(a.score(tests[0]), b.score(tests[0]))


def test_checkpoint_is_safetensors_and_checked(data, tmp_path):
    from safetensors.torch import load_file

    train, tests = data
    det = GnnTRandomEdges(preset="tiny", progress=False).fit(train)
    det.save(tmp_path / "m")
    files = sorted(p.name for p in (tmp_path / "m").iterdir())
    assert files == ["detector.json", "model.json", "weights.safetensors"]
    tensors = load_file(tmp_path / "m" / "weights.safetensors")
    assert "model.edge_index" in tensors and "extra.scale" in tensors
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    assert meta["t_max"] == max(ep.T for ep in train)
    assert meta["entity_names"] == list(train[0].entity_names)
    assert meta["config"]["edges"] == "random"
    loaded = GnnTRandomEdges.load(tmp_path / "m")
    assert torch.equal(loaded.model_.edge_index, det.model_.edge_index)
    np.testing.assert_array_equal(loaded.score(tests[0]), det.score(tests[0]))

    bad = dict(meta, entity_names=["x", "y", "z"])
    (tmp_path / "m" / "model.json").write_text(json.dumps(bad))
    with pytest.raises(EntityMismatchError, match="entity list"):
        GnnTRandomEdges.load(tmp_path / "m")
    bad = dict(meta, payload_version=99)
    (tmp_path / "m" / "model.json").write_text(json.dumps(bad))
    with pytest.raises(DatasetError, match="payload_version 99"):
        GnnTRandomEdges.load(tmp_path / "m")


def test_score_definition():
    """score(t) = max over valid entities of the mean normalised error of ŷ_{t-k}[k], k ≤ L."""
    cfg = GnnTConfig(horizon=3, score_edge_weight=0.0)
    T, L, C = 6, 3, 2
    pos = np.zeros((T, C, 2))
    yhat = np.zeros((T, L, C, 2))  # perfect predictions of a static scene
    valid = np.ones((T, C), bool)
    scale, escale = np.ones((L, C)), np.ones(L)
    np.testing.assert_array_equal(prediction_scores(yhat, pos, valid, scale, escale, cfg), 0)
    yhat[1, 1, 0] = [0.3, 0.4]  # made at s=1 for t=3 (k=2), entity 0, error 0.5
    s = prediction_scores(yhat, pos, valid, scale, escale, cfg)
    # t=3 has predictions from s=2,1,0 (k=1,2,3): mean error 0.5 / 3
    np.testing.assert_allclose(s, [0, 0, 0, 0.5 / 3, 0, 0])
    scale[1, 0] = 0.5  # normalised by σ_{k=2, entity 0}
    np.testing.assert_allclose(prediction_scores(yhat, pos, valid, scale, escale, cfg)[3], 1 / 3)
    valid[3, 0] = False  # the erring entity unobserved at t=3: masked out
    assert prediction_scores(yhat, pos, valid, scale, escale, cfg)[3] == 0
    mean_cfg = GnnTConfig(horizon=3, score_reduce="mean", score_edge_weight=0.0)
    valid[3, 0] = True
    np.testing.assert_allclose(
        prediction_scores(yhat, pos, valid, scale, escale, mean_cfg)[3], 1 / 6
    )
    valid[1, 0] = False  # the erring prediction came from a step where entity 0 was unseen
    np.testing.assert_allclose(prediction_scores(yhat, pos, valid, scale, escale, cfg)[3], 0)
    valid[:3, 0] = False  # nothing predicted entity 0 from an observation: only entity 1 counts
    yhat[2, 0, 1] = [0.6, 0.8]  # made at s=2 for t=3 (k=1), entity 1, error 1
    np.testing.assert_allclose(prediction_scores(yhat, pos, valid, scale, escale, cfg)[3], 1 / 3)
    valid[:] = True
    yhat[2, 0, 1] = 0.0
    # edge term: |d̂ - d| of the one pair, averaged over the 3 predictions, weight 2
    edge_cfg = GnnTConfig(horizon=3, score_edge_weight=2.0)
    d_err = abs(np.hypot(0.3, 0.4) - 0.0)
    expect = 1 / 3 + 2.0 * d_err / 3
    np.testing.assert_allclose(
        prediction_scores(yhat, pos, valid, scale, escale, edge_cfg)[3], expect
    )


def test_score_warmup_and_failure_signal():
    """A 40 px misplacement: the carry towards the wrong target raises the prediction error."""
    nom, fail = toy_dataset(12, 4, seed=3, offset_px=40.0)
    det = GnnT(preset="tiny", config={"window": 10, "horizon": 8}, epochs=8, progress=False).fit(
        nom[:8]
    )
    s_nom = [det.score(ep) for ep in nom[8:]]
    s_fail = [det.score(ep) for ep in fail]
    assert all(s[0] == 0.0 for s in s_nom + s_fail)  # nothing predicts step 0
    peak_fail = np.mean([s[ep.onset_step :].max() for s, ep in zip(s_fail, fail, strict=True)])
    assert peak_fail > 1.1 * np.mean([s.max() for s in s_nom])


def test_windows():
    np.testing.assert_array_equal(
        window_frame_index(3, 4), [[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 2]]
    )
    nom, _ = toy_dataset(2, 0, seed=1)
    ws = build_windows(nom, m=5, horizon=3, t_max=100, stride=2)
    assert len(ws) == sum(len(range(0, ep.T - 3, 2)) for ep in nom)
    k = int(np.argmax(ws.episode == 1))  # first window of the second episode starts at frame T0
    assert ws.frame_index[k].tolist() == [nom[0].T] * 5
    assert ws.target_index[k].tolist() == [nom[0].T + 1, nom[0].T + 2, nom[0].T + 3]
    assert ws.progress.max() <= 1
    tr, va = split_episodes(10, 0.2, seed=0)
    assert len(va) == 2 and not set(tr) & set(va)
    assert np.array_equal(split_episodes(10, 0.2, seed=0)[1], va)
    assert len(split_episodes(1, 0.5, seed=0)[1]) == 0
    ring: FrameRing[int] = FrameRing(4)
    rows = []
    for k in range(6):
        ring.push(k)
        rows.append(ring.window())
    np.testing.assert_array_equal(rows, window_frame_index(6, 4))  # stream == batched windows


@pytest.mark.parametrize("cuda", [True, False])
def test_pick_device(cuda, monkeypatch):
    """The real pick_device: auto follows CUDA availability, names pass through, junk is refused."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: cuda)
    want = torch.device("cuda" if cuda else "cpu")
    assert pick_device(None) == want and pick_device("auto") == want
    assert pick_device("cpu") == torch.device("cpu")
    assert pick_device("cuda:1") == torch.device("cuda", 1)  # explicit names are not checked
    with pytest.raises(ConfigError, match="unknown device 'gpu0'"):
        pick_device("gpu0")


def test_seeded_restores_determinism_state(monkeypatch):
    """Training switches deterministic algorithms and cuDNN flags on, and restores them."""
    from watchdog.detectors.torch_detector import CUBLAS_WORKSPACE, seeded

    monkeypatch.delenv("CUBLAS_WORKSPACE_CONFIG", raising=False)
    cudnn = torch.backends.cudnn
    monkeypatch.setattr(cudnn, "benchmark", True)
    before = (torch.are_deterministic_algorithms_enabled(), cudnn.deterministic)
    with seeded(0):
        assert torch.are_deterministic_algorithms_enabled()
        assert torch.is_deterministic_algorithms_warn_only_enabled()
        assert cudnn.deterministic and not cudnn.benchmark
        assert os.environ["CUBLAS_WORKSPACE_CONFIG"] == CUBLAS_WORKSPACE
    assert (torch.are_deterministic_algorithms_enabled(), cudnn.deterministic) == before
    assert cudnn.benchmark and "CUBLAS_WORKSPACE_CONFIG" not in os.environ
    monkeypatch.setenv("CUBLAS_WORKSPACE_CONFIG", ":16:8")  # a user's setting is kept
    with seeded(0):
        assert os.environ["CUBLAS_WORKSPACE_CONFIG"] == ":16:8"
    assert os.environ["CUBLAS_WORKSPACE_CONFIG"] == ":16:8"


def test_import_watchdog_does_not_load_torch():
    code = "import sys, watchdog, watchdog.detectors.registry, watchdog.detectors.windows; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_entity_scores_definition():
    """Node term e_i ("max": its max is the node part of the score; "mean": e_i / |usable|,
    rows sum to the score) plus half of each counted pair's share of the relational mean."""
    T, L, C = 6, 3, 3
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(T, C, 2))
    yhat = pos[None, :L].repeat(T, 0) + rng.normal(scale=0.1, size=(T, L, C, 2))
    valid = np.ones((T, C), bool)
    valid[4, 2] = False  # entity 2 unobserved at t=4: no node term, no pairs
    scale, escale = np.ones((L, C)), np.ones(L)
    for reduce, w in (("max", 0.0), ("max", 2.0), ("mean", 0.0), ("mean", 2.0)):
        cfg = GnnTConfig(horizon=L, score_reduce=reduce, score_edge_weight=w)
        s = prediction_scores(yhat, pos, valid, scale, escale, cfg)
        a = prediction_scores(yhat, pos, valid, scale, escale, cfg, entities=True)
        node = prediction_scores(yhat, pos, valid, scale, escale, replace(cfg, score_edge_weight=0))
        node_a = prediction_scores(
            yhat, pos, valid, scale, escale, replace(cfg, score_edge_weight=0), entities=True
        )
        assert a.shape == (T, C) and a[0].sum() == 0 and a[4, 2] == 0
        rel = a - node_a  # each entity's share of the relational term
        np.testing.assert_allclose(rel.sum(1), s - node, atol=1e-12)
        if reduce == "max":
            np.testing.assert_allclose(node_a.max(1), node, atol=1e-12)
        else:
            np.testing.assert_allclose(a.sum(1), s, atol=1e-12)
        if w:  # pairs (0,1),(0,2),(1,2) at t=3: entity 0 holds half of its two pairs
            i, j = np.triu_indices(C, 1)
            pred = np.stack([yhat[3 - k, k - 1] for k in range(1, L + 1)])  # (L, C, 2)
            dh = np.linalg.norm(pred[:, i] - pred[:, j], axis=-1)
            do = np.linalg.norm(pos[3, i] - pos[3, j], axis=-1)
            r = np.abs(dh - do).mean(0) / len(i)  # each pair's share of the mean
            np.testing.assert_allclose(rel[3, 0], 0.5 * w * (r[0] + r[1]), atol=1e-12)


def test_flow_head_does_not_attribute(data):
    from watchdog.core.errors import NotAvailableError

    train, tests = data
    det = GnnTFlow(preset="tiny", progress=False)
    assert not det.can_attribute()
    with pytest.raises(NotAvailableError, match="does not attribute"):
        det.fit(train).entity_scores(tests[0])
    assert not GnnT(preset="tiny", config={"head": "flow"}).can_attribute()


@pytest.mark.parametrize("cls", [GnnT, VARIANTS[-1]], ids=lambda c: c.name)
def test_scene_frame_contract_and_shift_invariance(cls, data, tmp_path):
    """frame='scene' (issue #17): the contract holds, and shifting the whole workspace of a test
    episode leaves its scores unchanged (the image frame does not)."""
    train, tests = data
    check_frame_options(cls, train, tests, tmp_path, RTOL, ATOL)


def test_cpu_scene_preset_is_cpu_in_the_scene_frame_with_twice_the_epochs(data, tmp_path):
    """``cpu-scene`` (issue #17, docs/sensitivity.md section 5) differs from ``cpu`` only in the
    frame and the 80-epoch budget; the other frame twins keep their base preset's epochs; the
    preset's architecture passes the detector contract (2 epochs to keep it fast)."""
    cpu, scene = GnnT(preset="cpu").resolved_config(), GnnT(preset="cpu-scene").resolved_config()
    assert (cpu.frame, cpu.epochs, scene.frame, scene.epochs) == ("image", 40, "scene", 80)
    assert replace(scene, frame="image", epochs=40) == cpu
    assert GnnT(preset="cpu-objects").resolved_config().epochs == 40
    assert GnnT(preset="paper-scene").resolved_config().epochs == 100
    train, tests = data
    check_detector(
        GnnT(preset="cpu-scene", epochs=2, progress=False),
        train,
        test_episodes=tests,
        tmp_dir=tmp_path,
        rtol=RTOL,
        atol=ATOL,
    )


# ---------------------------------------------------------------- incremental stream (issue #21)
def _gappy(ep: Episode) -> Episode:
    """``ep`` with an interior gap of entity 0, a stretch longer than m with no valid entity at
    all, and entity 1 reappearing late: windows slide past m over every kind of gap."""
    valid = ep.valid.copy()
    valid[8:20, 0] = False
    valid[25:34] = False  # whole windows (m = 6) with no valid token: attend to all
    valid[:40, 1] = False
    pos = ep.positions.copy()
    pos[~valid] = np.nan
    return ep.replace(
        positions=forward_fill(pos, valid), valid=valid, episode_id=ep.episode_id + "-gappy"
    )


@pytest.mark.parametrize("layers", [1, 3])
def test_incremental_stream_equals_batch(layers, data):
    """The stream caches each frame's spatial encoding (dense GATv2) and runs the incremental
    temporal pass (layer-1 projections split, last layer on the current frame's queries only);
    its scores and attribution equal the batch ones, over sliding windows and gaps."""
    train, tests = data
    det = GnnT(preset="tiny", config={"transformer_layers": layers}, progress=False, seed=2)
    det.fit(train)
    for ep in [_gappy(tests[0]), tests[1], *gap_variants(tests[:1])]:
        assert ep.T > 3 * det.model_.cfg.window
        stream = det.stream(ep)
        # the incremental paths are taken
        assert stream.dense is not None and stream.inc is not None
        scores, rows = [], []
        for k in range(ep.T):
            scores.append(stream.update(ep.positions[k], ep.valid[k]))
            rows.append(stream.entity_scores_)
        np.testing.assert_allclose(scores, det.score(ep), rtol=RTOL, atol=ATOL)
        np.testing.assert_allclose(np.stack(rows), det.entity_scores(ep), rtol=RTOL, atol=ATOL)


def test_stream_paths_by_variant(data):
    """Only configs the incremental parts reproduce take them; the others keep the generic path
    (model.spatial / model.temporal over the cached frames), checked by test_check_detector."""
    from watchdog.detectors.gnnt.stream import supports_dense_spatial, supports_incremental

    train, _ = data
    expect = {
        GnnT: (True, True),
        GnnTRandomEdges: (False, True),  # random pairs may repeat: PyG's sparse softmax
        GnnTTransformerOnly: (False, True),  # linear spatial encoder
        GnnTGnnOnly: (True, False),  # MLP over time
        GnnTMLP: (False, False),
    }
    for cls, (dense, inc) in expect.items():
        det = cls(preset="tiny", epochs=1, progress=False).fit(train[:2])
        assert (supports_dense_spatial(det.model_), supports_incremental(det.model_)) == (
            dense,
            inc,
        ), cls.name
        stream = det.stream(train[0])
        assert (stream.dense is not None, stream.inc is not None) == (dense, inc)


def _net(C: int, seed: int, **over) -> GnnTNet:
    cfg = GnnTConfig(**{**PRESETS["tiny"], "dropout": 0.1, **over})
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        net = GnnTNet(cfg, torch.arange(C) % 3, 3, torch.as_tensor(edge_set(C)))
    return net.eval()


@settings(max_examples=40, deadline=None)
@given(
    C=st.integers(1, 8),
    seed=st.integers(0, 10_000),
    edge_features=st.booleans(),
)
def test_dense_spatial_equals_pyg_gatv2(C, seed, edge_features):
    """DenseSpatial (one frame as a dense (C, C) attention) == GnnTNet.spatial through PyTorch
    Geometric's GATv2Conv, with invalid entities, coincident points and isolated nodes."""
    from watchdog.detectors.gnnt.stream import DenseSpatial

    net = _net(C, seed, edge_features=edge_features)
    g = torch.Generator().manual_seed(seed)
    with torch.inference_mode():
        dense = DenseSpatial(net)
        for _ in range(5):
            pos = torch.rand(1, C, 2, generator=g)
            if C > 2:
                pos[0, 2] = pos[0, 1]  # coincident points: d = 0, θ = 0
            valid = torch.rand(1, C, generator=g) < 0.6
            ref = net.spatial(pos, valid)[0]
            torch.testing.assert_close(dense(pos[0], valid[0]), ref, rtol=1e-5, atol=1e-5)


@settings(max_examples=25, deadline=None)
@given(
    C=st.integers(1, 6),
    layers=st.integers(1, 3),
    seed=st.integers(0, 10_000),
    pos_enc=st.sampled_from([("time", "entity", "progress"), ("time",), ()]),
)
def test_incremental_temporal_equals_encoder(C, layers, seed, pos_enc):
    """IncrementalTemporal.tokens == GnnTNet.temporal on the same window at every step, the
    window sliding past m, with random validity (including windows with no valid token)."""
    from watchdog.detectors.gnnt.stream import IncrementalTemporal, window_slots

    net = _net(C, seed, transformer_layers=layers, pos_enc=pos_enc)
    m, d = net.cfg.window, net.cfg.hidden
    g = torch.Generator().manual_seed(seed)
    T = 3 * m
    h = torch.randn(T, C, d, generator=g)
    valid = torch.rand(T, C, generator=g) < 0.7
    valid[m : 2 * m] = False  # a full window of missing entities
    prog = torch.linspace(0, 1, T)
    idx = torch.as_tensor(window_frame_index(T, m))
    inc = IncrementalTemporal(net)
    with torch.inference_mode():
        for t in range(T):
            assert torch.equal(window_slots(t, m), idx[t] % m)
            inc.push(h[t], valid[t])
            ref = net.temporal(h[idx[t]][None], prog[t : t + 1], valid[idx[t]][None])
            got = inc.tokens(prog[t : t + 1])
            keep = valid[t]  # invalid entities' tokens are never counted in a score
            torch.testing.assert_close(got[0, keep], ref[0, keep], rtol=1e-5, atol=1e-5)


def test_window_ring_views_are_the_windows():
    """WindowRing (the doubled ring of the incremental stream) gives, at every step, the frames
    of the window ending there, oldest first (warm-up repeats frame 0), as one view."""
    from watchdog.detectors.gnnt.stream import WindowRing

    m, T = 5, 17
    frames = torch.arange(T * 3, dtype=torch.float32).reshape(T, 3)
    idx = torch.as_tensor(window_frame_index(T, m))
    ring = WindowRing(m)
    for t in range(T):
        ring.push(x=frames[t])
        win = ring.window("x")
        assert torch.equal(win, frames[idx[t]]), t
        buf = ring.buf["x"]
        assert win.untyped_storage().data_ptr() == buf.untyped_storage().data_ptr()  # a view


@settings(max_examples=25, deadline=None)
@given(
    C=st.integers(1, 6),
    layers=st.integers(1, 3),
    seed=st.integers(0, 10_000),
    masked=st.booleans(),
    explicit=st.booleans(),
)
def test_training_encoder_equals_the_module(C, layers, seed, masked, explicit):
    """In training, GnnTNet.temporal runs the encoder as functions, the last layer on the last C
    tokens (watchdog.detectors.gnnt.encoder): its tokens and every parameter gradient equal
    nn.TransformerEncoder's in training mode (dropout 0), with and without missing entities,
    with explicit attention (the CPU default) and with the fused kernel (other devices)."""
    from unittest import mock

    import watchdog.detectors.gnnt.model as model
    from watchdog.detectors.gnnt.encoder import encode_last

    net = _net(C, seed, transformer_layers=layers, dropout=0.0).train()
    assert net.layerwise_encoder
    m, d = net.cfg.window, net.cfg.hidden
    g = torch.Generator().manual_seed(seed)
    B = 3
    h = torch.randn(B, m, C, d, generator=g)
    valid = torch.rand(B, m, C, generator=g) < 0.6 if masked else torch.ones(B, m, C, dtype=bool)
    valid[0] = False  # a window with no valid token attends to every token
    prog = torch.rand(B, generator=g)
    w = torch.randn(B, C, d, generator=g)

    with mock.patch.object(model, "encode_last", lambda *a: encode_last(*a, explicit=explicit)):
        got = net.temporal(h, prog, valid)
    (got * w).sum().backward()
    grads = {k: p.grad.clone() for k, p in net.named_parameters() if p.grad is not None}
    net.zero_grad()
    net.layerwise_encoder = False  # the module itself, same parameters
    ref = net.temporal(h, prog, valid)
    (ref * w).sum().backward()
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5)
    assert grads  # the encoder's parameters got gradients
    for k, p in net.named_parameters():
        if p.grad is not None:
            torch.testing.assert_close(grads[k], p.grad, rtol=1e-4, atol=1e-5, msg=k)


def test_training_encoder_dropout_is_seeded_and_off_in_eval():
    """With dropout, the training pass drops attention weights and activations (tokens differ
    from evaluation), the same ones under the same seed; evaluation keeps the module."""
    net = _net(4, 0, transformer_layers=2, dropout=0.3).train()
    g = torch.Generator().manual_seed(1)
    h = torch.randn(2, net.cfg.window, 4, net.cfg.hidden, generator=g)
    prog = torch.rand(2, generator=g)
    with torch.random.fork_rng():
        torch.manual_seed(5)
        a = net.temporal(h, prog)
        torch.manual_seed(5)
        b = net.temporal(h, prog)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    with torch.no_grad():
        e = net.eval().temporal(h, prog)
    assert (a - e).abs().max() > 1e-3
