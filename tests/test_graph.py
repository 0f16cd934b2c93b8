import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from watchdog.core.graph import build_graphs, edge_features, edge_index, node_features

# Quarter-pixel grid: translations are exact, so the check is not about float round-off of
# nearly coincident points (whose direction is then ill-defined).
coords = st.integers(-2000, 2000).map(lambda v: v / 4)


@st.composite
def tracks(draw):
    T = draw(st.integers(1, 6))
    C = draw(st.integers(2, 5))
    return draw(arrays(np.float64, (T, C, 2), elements=coords))


@settings(max_examples=60, deadline=None)
@given(tracks(), st.tuples(coords, coords))
def test_edge_properties(pos, shift):
    e = edge_features(pos)
    T, C = pos.shape[:2]
    assert e.shape == (T, C * (C - 1), 5)
    np.testing.assert_allclose(
        edge_features(pos + np.array(shift)), e, atol=1e-6
    )  # translation invariance
    src, dst = edge_index(C)
    np.testing.assert_allclose(e[..., 2], np.linalg.norm(e[..., :2], axis=-1), atol=1e-9)  # d = |o|
    np.testing.assert_allclose(e[..., 3] ** 2 + e[..., 4] ** 2, 1.0, atol=1e-9)
    # o_ij = -o_ji: find the reversed edge
    lookup = {(int(s), int(d)): k for k, (s, d) in enumerate(zip(src, dst, strict=True))}
    for k, (s, d) in enumerate(zip(src, dst, strict=True)):
        np.testing.assert_allclose(e[:, k, :2], -e[:, lookup[(int(d), int(s))], :2], atol=1e-9)
        np.testing.assert_allclose(
            e[:, k, :2], pos[:, s] - pos[:, d], atol=1e-9
        )  # o_ij = p_j - p_i


def test_tiny_graph_by_hand():
    pos = np.array([[[0.0, 0.0], [3.0, 4.0]], [[1.0, 0.0], [3.0, 4.0]]])
    g = build_graphs(pos, np.array([[True, True], [True, False]]))
    np.testing.assert_array_equal(g.edge_index, [[1, 0], [0, 1]])  # (source j, target i)
    np.testing.assert_allclose(g.edges[0, 0], [3, 4, 5, 0.6, 0.8])
    np.testing.assert_allclose(g.nodes[1, 0], [1, 0, 1, 0])
    np.testing.assert_allclose(g.nodes[0, 0, 2:], [0, 0])
    assert g.edge_mask.tolist() == [[True, True], [False, False]]
    assert node_features(pos).shape == (2, 2, 4)


def test_pyg_tensors():
    import torch

    pos = np.random.default_rng(0).uniform(size=(3, 4, 2))
    d = build_graphs(pos, np.ones((3, 4), bool)).to_pyg(2)
    assert d.x.shape == (4, 4) and d.edge_index.shape == (2, 12) and d.edge_attr.shape == (12, 5)
    assert d.edge_index.dtype == torch.int64
