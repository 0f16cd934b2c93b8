"""The graph stage (watchdog.core.graph), checked against independent computations.

The builder is written once for NumPy and torch; here it is compared with a per-edge loop
(``math.hypot`` / ``math.atan2``), with networkx's complete digraph for the edge set, with
PyTorch Geometric's own batching for the disjoint union, and GnnT's spatial encoder is checked
to run on exactly the graph the builder gives.
"""

import math

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from watchdog.core.graph import (
    batch_edges,
    build_graphs,
    edge_features,
    edge_mask,
    edge_set,
    entity_pairs,
    full_edge_index,
    node_features,
    random_edge_index,
)

# Quarter-pixel grid: translations are exact, so the check is not about float round-off of
# nearly coincident points (whose direction is then ill-defined).
coords = st.integers(-2000, 2000).map(lambda v: v / 4)


@st.composite
def tracks(draw, max_T=6):
    """(T, C, 2) positions on the grid (coincident points included) and (T, C) validity."""
    T = draw(st.integers(1, max_T))
    C = draw(st.integers(1, 5))
    pos = draw(arrays(np.float64, (T, C, 2), elements=coords))
    valid = draw(arrays(np.bool_, (T, C)))
    return pos, valid


def brute_edges(pos, valid, ei):
    """Per-edge loop: attribute [o^x, o^y, d, cos θ, sin θ] of o = p_src − p_dst, and mask."""
    T, E = pos.shape[0], ei.shape[1]
    attr, mask = np.zeros((T, E, 5)), np.zeros((T, E), bool)
    for t in range(T):
        for e in range(E):
            j, i = int(ei[0, e]), int(ei[1, e])  # source j, target i
            ox, oy = pos[t, j] - pos[t, i]
            d = math.hypot(ox, oy)
            theta = math.atan2(oy, ox) if d > 0 else 0.0
            attr[t, e] = [ox, oy, d, math.cos(theta), math.sin(theta)]
            mask[t, e] = valid[t, i] and valid[t, j]
    return attr, mask


@settings(max_examples=60, deadline=None)
@given(tracks())
def test_full_edge_set_is_the_complete_digraph(tv):
    pos, _ = tv
    C = pos.shape[1]
    ei = full_edge_index(C)
    assert ei.dtype == np.int64 and ei.shape == (2, C * (C - 1))
    want = set(nx.complete_graph(C, create_using=nx.DiGraph).edges())  # (u, v), u != v
    assert {(int(s), int(d)) for s, d in ei.T} == want  # every ordered pair exactly once
    assert len(want) == ei.shape[1]
    np.testing.assert_array_equal(ei[1], np.sort(ei[1], kind="stable"))  # grouped by target
    np.testing.assert_array_equal(edge_set(C, "full"), ei)
    i, j = entity_pairs(C)
    assert {(int(a), int(b)) for a, b in zip(i, j, strict=True)} == set(
        nx.complete_graph(C).edges()
    )
    assert (i < j).all()


@settings(max_examples=60, deadline=None)
@given(tracks(), st.integers(0, 2**31), st.booleans())
def test_edges_match_a_per_edge_loop(tv, seed, random_edges):
    pos, valid = tv
    C = pos.shape[1]
    ei = edge_set(C, "random" if random_edges else "full", seed=seed)
    attr, mask = brute_edges(pos, valid, ei)
    np.testing.assert_allclose(edge_features(pos, ei), attr, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(edge_mask(valid, ei), mask)
    g = build_graphs(pos, valid, ei)
    np.testing.assert_array_equal(g.edges, edge_features(pos, ei))
    np.testing.assert_array_equal(g.edge_mask, mask)
    np.testing.assert_array_equal(g.node_mask, valid)


@settings(max_examples=60, deadline=None)
@given(tracks())
def test_nodes_hide_unobserved_positions(tv):
    pos, valid = tv
    nodes = node_features(pos, valid)
    T, C = valid.shape
    assert nodes.shape == (T, C, 3) and nodes.dtype == pos.dtype
    for t in range(T):
        for i in range(C):
            want = [*pos[t, i], 1.0] if valid[t, i] else [0.0, 0.0, 0.0]
            assert nodes[t, i].tolist() == want
    junk = np.where(valid[..., None], pos, 1e6)  # a placeholder never reaches the nodes
    np.testing.assert_array_equal(node_features(junk, valid), nodes)


@settings(max_examples=60, deadline=None)
@given(tracks(), st.tuples(coords, coords))
def test_edge_properties(tv, shift):
    pos, _ = tv
    e = edge_features(pos)
    T, C = pos.shape[:2]
    assert e.shape == (T, C * (C - 1), 5)
    np.testing.assert_allclose(
        edge_features(pos + np.array(shift)), e, atol=1e-6
    )  # translation invariance (§3.1 (i))
    np.testing.assert_allclose(e[..., 2], np.linalg.norm(e[..., :2], axis=-1), atol=1e-9)
    np.testing.assert_allclose(e[..., 3] ** 2 + e[..., 4] ** 2, 1.0, atol=1e-9)
    src, dst = full_edge_index(C)
    lookup = {(int(s), int(d)): k for k, (s, d) in enumerate(zip(src, dst, strict=True))}
    for k, (s, d) in enumerate(zip(src, dst, strict=True)):  # o_ij = -o_ji
        np.testing.assert_allclose(e[:, k, :2], -e[:, lookup[(int(d), int(s))], :2], atol=1e-9)


def test_tiny_graph_by_hand():
    pos = np.array([[[0.0, 0.0], [3.0, 4.0]], [[1.0, 0.0], [3.0, 4.0]]])
    g = build_graphs(pos, np.array([[True, True], [True, False]]))
    np.testing.assert_array_equal(g.edge_index, [[1, 0], [0, 1]])  # (source j, target i)
    np.testing.assert_allclose(g.edges[0, 0], [3, 4, 5, 0.6, 0.8])
    np.testing.assert_allclose(g.edges[1, 1], [-2, -4, math.sqrt(20), -1 / 5**0.5, -2 / 5**0.5])
    np.testing.assert_array_equal(g.nodes[1], [[1, 0, 1], [0, 0, 0]])  # entity 1 unobserved
    assert g.edge_mask.tolist() == [[True, True], [False, False]]
    coincident = edge_features(np.zeros((1, 2, 2)))
    np.testing.assert_array_equal(coincident[0], [[0, 0, 0, 1, 0]] * 2)  # θ = 0 at d = 0


def test_random_edges_are_a_seeded_uniform_draw():
    a, b = random_edge_index(5, 3), random_edge_index(5, 3)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (2, 20) and a.dtype == np.int64 and 0 <= a.min() and a.max() < 5
    assert not np.array_equal(a, random_edge_index(5, 4))
    assert random_edge_index(1, 0).shape == (2, 1)
    with pytest.raises(ValueError, match="edge set must be one of"):
        edge_set(3, "knn")


# ----------------------------------------------------------------------------- torch
torch_tv = tracks(max_T=4)


@settings(max_examples=40, deadline=None)
@given(torch_tv, st.booleans())
def test_torch_inputs_give_the_numpy_graph(tv, random_edges):
    """One formula: the same functions on float32 tensors equal NumPy on the float32 values."""
    torch = pytest.importorskip("torch")
    pos, valid = tv
    C = pos.shape[1]
    ei = edge_set(C, "random" if random_edges else "full", seed=7)
    p32 = pos.astype(np.float32)
    tp, tvld, tei = torch.as_tensor(p32), torch.as_tensor(valid), torch.as_tensor(ei)
    nodes = node_features(tp, tvld)
    assert isinstance(nodes, torch.Tensor) and nodes.dtype == torch.float32
    np.testing.assert_array_equal(nodes.numpy(), node_features(p32, valid))
    np.testing.assert_allclose(
        edge_features(tp, tei).numpy(), edge_features(p32, ei), rtol=1e-6, atol=1e-6
    )
    np.testing.assert_array_equal(edge_mask(tvld, tei).numpy(), edge_mask(valid, ei))


@settings(max_examples=40, deadline=None)
@given(torch_tv, st.booleans())
def test_batch_edges_match_pyg_batching(tv, attributes):
    """The disjoint union of the frames equals PyG's Batch of the per-frame masked graphs."""
    torch = pytest.importorskip("torch")
    from torch_geometric.data import Batch, Data

    pos, valid = tv
    g = build_graphs(pos, valid)
    frames = []
    for t in range(g.T):
        keep = g.edge_mask[t]
        frames.append(
            Data(
                x=torch.as_tensor(g.nodes[t]),
                edge_index=torch.as_tensor(g.edge_index[:, keep]),
                edge_attr=torch.as_tensor(g.edges[t][keep]),
            )
        )
    ref = Batch.from_data_list(frames)
    ei, ea = batch_edges(
        torch.as_tensor(pos), torch.as_tensor(valid), torch.as_tensor(g.edge_index),
        attributes=attributes,
    )  # fmt: skip
    np.testing.assert_array_equal(ei.numpy(), ref.edge_index.numpy())
    if attributes:
        np.testing.assert_allclose(ea.numpy(), ref.edge_attr.numpy(), rtol=1e-12, atol=1e-12)
    else:
        assert ea is None
    np_ei, _ = batch_edges(pos, valid, g.edge_index, attributes=False)  # NumPy: same union
    np.testing.assert_array_equal(np_ei, ref.edge_index.numpy())


def test_pyg_tensors():
    torch = pytest.importorskip("torch")
    pos = np.random.default_rng(0).uniform(size=(3, 4, 2))
    d = build_graphs(pos, np.ones((3, 4), bool)).to_pyg(2)
    assert d.x.shape == (4, 3) and d.edge_index.shape == (2, 12) and d.edge_attr.shape == (12, 5)
    assert d.edge_index.dtype == torch.int64


@pytest.mark.parametrize("edges", ["full", "random"])
def test_gnnt_spatial_runs_on_the_built_graph(edges):
    """GnnT's encoder = its GATv2 layers run by hand on the PyG batch of the built graphs."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("torch_geometric")
    from torch_geometric.data import Batch, Data

    from watchdog.detectors.gnnt.detector import GnnTConfig
    from watchdog.detectors.gnnt.model import GnnTNet

    C, G = 4, 3
    cfg = GnnTConfig(
        window=2, horizon=1, hidden=8, gat_heads=2, transformer_layers=1, transformer_heads=2,
        edges=edges,
    )  # fmt: skip
    ei = edge_set(C, edges, seed=5)
    torch.manual_seed(0)
    net = GnnTNet(cfg, torch.arange(C), C, torch.as_tensor(ei)).eval()
    rng = np.random.default_rng(1)
    pos = rng.uniform(size=(G, C, 2)).astype(np.float32)
    valid = rng.random((G, C)) < 0.7
    g = build_graphs(pos, valid, ei)
    emb = net.class_emb(net.classes).detach().numpy()  # (C, 16)
    frames = []
    for t in range(G):
        keep = g.edge_mask[t]
        x = np.concatenate([g.nodes[t], emb], axis=-1)  # v0 = [x·v ‖ v ‖ e]
        frames.append(
            Data(
                x=torch.as_tensor(x, dtype=torch.float32),
                edge_index=torch.as_tensor(g.edge_index[:, keep]),
                edge_attr=torch.as_tensor(g.edges[t][keep], dtype=torch.float32),
            )
        )
    b = Batch.from_data_list(frames)
    with torch.no_grad():
        h = b.x
        for conv in net.convs:
            h = torch.nn.functional.elu(conv(h, b.edge_index, b.edge_attr))
        out = net.spatial(torch.as_tensor(pos), torch.as_tensor(valid))
    assert torch.equal(net.edge_index, torch.as_tensor(ei))
    np.testing.assert_allclose(out.numpy(), h.reshape(G, C, -1).numpy(), rtol=1e-5, atol=1e-6)
