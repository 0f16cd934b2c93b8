"""Kernels of watchdog.detectors.kernels against independent references (tslearn, similaritymeasures,
dense sampling, textbook double loops, np.corrcoef) and their batch/stream identities."""

from __future__ import annotations

import numpy as np
import pytest
import similaritymeasures
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from tslearn.metrics import soft_dtw as tslearn_soft_dtw

from watchdog.detectors import kernels as K

SETTINGS = settings(max_examples=40, deadline=None)


def curves(min_len: int = 1, max_len: int = 12) -> st.SearchStrategy[np.ndarray]:
    return st.integers(min_len, max_len).flatmap(
        lambda n: arrays(np.float64, (n, 2), elements=st.floats(-5, 5, width=32))
    )


# ----------------------------------------------------------------------------- Fréchet
def naive_frechet_matrix(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    n, m = len(P), len(Q)
    ca = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            d = np.sqrt(((P[i] - Q[j]) ** 2).sum())
            if i == 0 and j == 0:
                ca[i, j] = d
            elif i == 0:
                ca[i, j] = max(d, ca[i, j - 1])
            elif j == 0:
                ca[i, j] = max(d, ca[i - 1, j])
            else:
                ca[i, j] = max(d, min(ca[i - 1, j], ca[i - 1, j - 1], ca[i, j - 1]))
    return ca


@SETTINGS
@given(P=curves(), Q=curves())
def test_frechet_matches_similaritymeasures_and_double_loop(P, Q):
    ca = K.discrete_frechet_matrix(P, Q[None])[0]
    # The clamp scan uses only min/max: bit-identical to the textbook DP.
    np.testing.assert_array_equal(ca, naive_frechet_matrix(P, Q))
    ref = similaritymeasures.frechet_dist(P, Q)
    assert K.discrete_frechet(P, Q[None])[0] == pytest.approx(ref, rel=1e-12, abs=1e-12)


def test_frechet_batched_over_experts():
    rng = np.random.default_rng(1)
    P, Q = rng.normal(size=(9, 2)), rng.normal(size=(5, 14, 2))
    got = K.discrete_frechet(P, Q)
    assert got.shape == (5,)
    for b in range(5):
        assert got[b] == pytest.approx(similaritymeasures.frechet_dist(P, Q[b]), rel=1e-12)


def test_frechet_repeating_last_point_changes_nothing():
    """What AP-Fréchet relies on once the observed prefix outgrows an expert."""
    rng = np.random.default_rng(2)
    P, Q = rng.normal(size=(12, 2)), rng.normal(size=(6, 2))
    Qpad = K.pad_last([Q], 12)[0]
    assert K.discrete_frechet(P, Qpad[None])[0] == K.discrete_frechet(P, Q[None])[0]


# ----------------------------------------------------------------------------- soft-DTW
@SETTINGS
@given(P=curves(1, 10), Q=curves(1, 10), gamma=st.sampled_from([1e-3, 0.1, 1.0, 10.0]))
def test_soft_dtw_matches_tslearn(P, Q, gamma):
    ref = tslearn_soft_dtw(P, Q, gamma=gamma)
    got = K.soft_dtw(P, Q[None], gamma)[0]
    assert got == pytest.approx(ref, rel=1e-9, abs=1e-9 * (1 + abs(ref)))


def naive_soft_dtw_matrix(P: np.ndarray, Q: np.ndarray, gamma: float) -> np.ndarray:
    n, m = len(P), len(Q)
    R = np.full((n + 1, m + 1), np.inf)
    R[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            c = ((P[i - 1] - Q[j - 1]) ** 2).sum()
            R[i, j] = c + K.softmin(np.array([R[i - 1, j - 1], R[i - 1, j], R[i, j - 1]]), gamma)
    return R[1:, 1:]


def test_soft_dtw_matrix_matches_recurrence_everywhere():
    rng = np.random.default_rng(3)
    P, Q = rng.normal(size=(7, 2)), rng.normal(size=(2, 9, 2))
    for gamma in (0.01, 1.0):
        got = K.soft_dtw_matrix(P, Q, gamma)
        for b in range(2):
            np.testing.assert_allclose(got[b], naive_soft_dtw_matrix(P, Q[b], gamma), rtol=1e-10)


def test_softmin_limits():
    x = np.array([3.0, 1.0, 2.0])
    assert K.softmin(x, 1e-6) == pytest.approx(1.0)
    assert K.softmin(np.array([np.inf, 2.0]), 0.5) == pytest.approx(2.0)


# ----------------------------------------------------------------------------- polylines
def dense_distance(points: np.ndarray, vertices: np.ndarray, n: int = 4001) -> np.ndarray:
    """Brute force: distance to the nearest of n samples per segment (error <= half a spacing)."""
    s = np.linspace(0, 1, n)[:, None]
    if len(vertices) == 1:
        dense = vertices
    else:
        dense = np.concatenate(
            [vertices[i] + s * (vertices[i + 1] - vertices[i]) for i in range(len(vertices) - 1)]
        )
    return np.sqrt(((points[:, None] - dense[None]) ** 2).sum(-1)).min(1)


@SETTINGS
@given(V=curves(1, 6), pts=curves(1, 5))
def test_point_polyline_distance_matches_dense_sampling(V, pts):
    got = K.point_polyline_distance(pts, V[None])[:, 0]
    dense = dense_distance(pts, V)
    seg = np.sqrt((np.diff(V, axis=0) ** 2).sum(-1)) if len(V) > 1 else np.zeros(1)
    half_spacing = seg.max() / 4000 / 2
    assert (got <= dense + 1e-9).all()  # exact distance never exceeds a sampled one
    assert (dense - got <= half_spacing + 1e-9).all()


def test_point_polyline_distance_simple_cases():
    V = np.array([[[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]])
    pts = np.array([[1.0, 1.0], [-1.0, 0.0], [3.0, 3.0], [1.0, -0.5]])
    np.testing.assert_allclose(K.point_polyline_distance(pts, V)[:, 0], [1.0, 1.0, np.sqrt(2), 0.5])


@SETTINGS
@given(
    seed=st.integers(0, 10_000),
    n_poly=st.integers(2, 6),
    k=st.sampled_from([1, 2, 8]),
    scale=st.sampled_from([0.01, 0.3, 3.0]),
)
def test_polyline_index_is_exact(seed, n_poly, k, scale):
    """KD-tree index == brute force, per group, with leave-one-owner-out, far points included."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, 25, size=n_poly)
    polys = [np.cumsum(rng.normal(size=(L, 2)) * scale, axis=0) for L in lengths]
    group = rng.integers(0, 2, size=n_poly)
    group[:2] = [0, 1]
    owner = np.arange(n_poly)
    index = K.PolylineIndex.from_polylines(polys, list(group), list(owner), k=k)
    pts = np.concatenate([rng.normal(size=(40, 2)), rng.normal(size=(5, 2)) * 200])
    pg = rng.integers(0, 2, size=len(pts))
    ex = rng.integers(0, n_poly, size=len(pts))
    d = K.point_polyline_distance(pts, K.pad_last(polys))  # (N, P)
    same = group[None] == pg[:, None]
    ref = np.where(same, d, np.inf).min(1)
    np.testing.assert_allclose(index.query(pts, pg), ref, rtol=1e-12, atol=1e-12)
    ref_ex = np.where(same & (owner[None] != ex[:, None]), d, np.inf).min(1)
    np.testing.assert_allclose(index.query(pts, pg, exclude=ex), ref_ex, rtol=1e-12, atol=1e-12)


def test_polyline_index_splits_long_segments_without_changing_geometry():
    polys = [np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[0.0, 1.0], [0.1, 1.0], [0.2, 1.0]])]
    index = K.PolylineIndex.from_polylines(polys, [0, 0])
    assert index.n_segments > 3 and index.h_max < 1.0
    pts = np.array([[5.0, -2.0], [11.0, 0.0], [0.15, 0.9]])
    ref = K.point_polyline_distance(pts, K.pad_last(polys)).min(1)
    np.testing.assert_allclose(index.query(pts, np.zeros(3, int)), ref, atol=1e-12)


def brute_nearest(index, pts, pg, ex=None):
    """The definition: min of segment_distance over the index's segments of the same group
    (and another owner), every segment tried. (N,)"""
    d = K.segment_distance(pts[:, None], index.a[None], index.b[None])  # (N, S)
    bad = index.group[None] != pg[:, None]
    if ex is not None:
        bad |= index.owner[None] == ex[:, None]
    return np.where(bad, np.inf, d).min(axis=1)


def bundle(rng, n_poly, length, noise, spread):
    """n_poly noisy, shifted copies of one random path: the leave-one-out geometry of a fit
    (the nearest other polyline far closer than a segment is long)."""
    base = np.cumsum(rng.normal(size=(length, 2)), axis=0)
    return [
        base + rng.uniform(-spread, spread, 2) + rng.normal(size=base.shape) * noise
        for _ in range(n_poly)
    ]


@SETTINGS
@given(
    seed=st.integers(0, 10_000),
    n_poly=st.integers(2, 12),
    noise=st.sampled_from([0.0, 0.01, 0.1]),
    spread=st.sampled_from([0.0, 0.05, 1.0]),
)
def test_polyline_index_leave_one_out_is_the_brute_force_minimum(seed, n_poly, noise, spread):
    """The fit's query (every expert point, its own expert excluded) == the brute-force
    definition, bit for bit: through the box tree (a large batch), through the ball (a stream
    step), and for points off the bundle and far away."""
    rng = np.random.default_rng(seed)
    polys = bundle(rng, n_poly, int(rng.integers(2, 30)), noise, spread)
    group = np.arange(n_poly) % 2
    index = K.PolylineIndex.from_polylines(polys, list(group), list(range(n_poly)))
    pts = np.concatenate(polys)
    pg = np.repeat(group, [len(p) for p in polys])
    ex = np.repeat(np.arange(n_poly), [len(p) for p in polys])
    ref = brute_nearest(index, pts, pg, ex)
    np.testing.assert_array_equal(index.query(pts, pg, exclude=ex), ref)  # tree (> SMALL)
    small = K.PolylineIndex(index.a, index.b, index.group, index.owner)
    small.SMALL = 10**9  # every batch through the ball: the stream's path (small index)
    np.testing.assert_array_equal(small.query(pts, pg, exclude=ex), ref)
    big = K.PolylineIndex(index.a, index.b, index.group, index.owner)
    big.SMALL = 0  # every uncertified point through the tree, one step too
    for i in rng.choice(len(pts), size=min(5, len(pts)), replace=False):
        np.testing.assert_array_equal(
            big.query(pts[i : i + 1], pg[i : i + 1], ex[i : i + 1]), ref[i : i + 1]
        )
    off = np.concatenate([pts + rng.normal(size=pts.shape) * 0.05, rng.normal(size=(20, 2)) * 100])
    og = rng.integers(0, 2, size=len(off))
    np.testing.assert_array_equal(big.query(off, og), brute_nearest(index, off, og))
    np.testing.assert_array_equal(small.query(off, og), brute_nearest(index, off, og))


@SETTINGS
@given(
    seed=st.integers(0, 10_000),
    n_poly=st.integers(2, 12),
    noise=st.sampled_from([0.0, 0.01, 0.1]),
)
def test_query_few_is_the_brute_force_minimum(seed, n_poly, noise):
    """The stream's few-point query == the brute-force definition, bit for bit: through the
    ball (small index) and through the box tree entered at its start level (large index), for
    points in the bundle, off it and far away (the widened-k fallback)."""
    rng = np.random.default_rng(seed)
    polys = bundle(rng, n_poly, int(rng.integers(20, 60)), noise, 0.05)
    group = np.arange(n_poly) % 2
    index = K.PolylineIndex.from_polylines(polys, list(group), list(range(n_poly)))
    pts = np.concatenate(polys)
    pts = np.concatenate([pts + rng.normal(size=pts.shape) * 0.02, rng.normal(size=(5, 2)) * 100])
    pg = rng.integers(0, 2, size=len(pts))
    ref = brute_nearest(index, pts, pg)
    tree = K.PolylineIndex(index.a, index.b, index.group)
    tree.BALL_MAX_SEGMENTS = 0
    tree._boxes = DeepStart(index.a, index.b, index.group)
    fine = K.PolylineIndex(index.a, index.b, index.group)
    fine.GRID_CELL = 0.2  # cells far smaller than segments: most points near a border
    coarse = K.PolylineIndex(index.a, index.b, index.group)
    coarse.GRID_CELL = 50.0  # one cell holds a whole group
    for lo in range(0, len(pts), 3):  # batches of 3, as a stream step's kept entities
        sl = slice(lo, lo + 3)
        for ix in (index, tree, fine, coarse):
            np.testing.assert_array_equal(ix.query_few(pts[sl], pg[sl]), ref[sl])
    assert tree._boxes.start_level > 0


def test_query_few_takes_every_path(monkeypatch):
    """The grid's certificate, its neighbour cells, the ball and box-tree finishes and the
    k-nearest path for points without a cell are each taken, and each gives the brute-force
    minimum."""
    rng = np.random.default_rng(11)
    polys = bundle(rng, 40, 60, 0.01, 0.05)
    group = np.arange(40) % 2
    index = K.PolylineIndex.from_polylines(polys, list(group), list(range(40)))
    pts = np.concatenate(polys)
    pts = np.concatenate([pts + rng.normal(size=pts.shape) * 0.3, rng.normal(size=(30, 2)) * 100])
    pg = rng.integers(0, 2, size=len(pts))
    ref = brute_nearest(index, pts, pg)
    calls = {"_ball": 0, "_refine": 0, "_query_knn_few": 0}
    for name in calls:
        real = getattr(K.PolylineIndex, name)

        def counted(self, *a, _real=real, _name=name, **kw):
            calls[_name] += 1
            return _real(self, *a, **kw)

        monkeypatch.setattr(K.PolylineIndex, name, counted)
    ball = K.PolylineIndex(index.a, index.b, index.group)
    tree = K.PolylineIndex(index.a, index.b, index.group)
    tree.BALL_MAX_SEGMENTS = 0
    for ix in (ball, tree):
        got = np.concatenate(
            [ix.query_few(pts[i : i + 2], pg[i : i + 2]) for i in range(0, len(pts), 2)]
        )
        np.testing.assert_array_equal(got, ref)
    assert all(calls.values()), calls
    n = len(pts)
    assert calls["_ball"] < n // 4  # most points end in their cell or its neighbours


class DeepStart(K._OBBTree):
    """Starts few-point queries as deep as the tree allows (the test trees are small)."""

    START_NODES = 10**9


def test_packed_distance_is_segment_distance_bit_for_bit():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(200, 2))
    b = a + rng.normal(size=(200, 2)) * rng.choice([0.0, 1e-3, 1.0], size=(200, 1))
    p = rng.normal(size=(200, 2)) * 2
    index = K.PolylineIndex(a, b, np.zeros(200, int))
    got = K._packed_distance(p[:, 0], p[:, 1], index._seg)
    np.testing.assert_array_equal(got, K.segment_distance(p, a, b))


def test_box_tree_partitions_the_segments_and_bounds_them():
    """Every segment sits in exactly one leaf of its group's tree, and every node's box contains
    its segments (the pruning bound is a true lower bound)."""
    rng = np.random.default_rng(5)
    polys = bundle(rng, 30, 40, 0.05, 0.5)
    group = np.arange(30) % 3
    index = K.PolylineIndex.from_polylines(polys, list(group), list(range(30)))
    tree = K._OBBTree(index.a, index.b, index.group)
    leaves = []
    for depth, lev in enumerate(tree.levels):
        box = lev["box"]
        for n in range(len(box)):
            segs = tree.perm[lev["start"][n] : lev["start"][n] + lev["size"][n]]
            assert len(np.unique(index.group[segs])) == 1
            c, s = box[n, 0], box[n, 1]
            for e in (index.a[segs], index.b[segs]):
                u, v = e[:, 0] * c + e[:, 1] * s, e[:, 1] * c - e[:, 0] * s
                assert (u >= box[n, 2] - 1e-12).all() and (u <= box[n, 3] + 1e-12).all()
                assert (v >= box[n, 4] - 1e-12).all() and (v <= box[n, 5] + 1e-12).all()
            if lev["n_child"][n] == 0:
                leaves.append(segs)
            else:
                kids = slice(lev["child"][n], lev["child"][n] + lev["n_child"][n])
                nxt = tree.levels[depth + 1]
                assert nxt["size"][kids].sum() == lev["size"][n]
    np.testing.assert_array_equal(np.sort(np.concatenate(leaves)), np.arange(index.n_segments))


# ----------------------------------------------------------------------------- arc length
def test_arc_length_resample_paper_eq11():
    P = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 3.0]])  # length 4, a repeated point
    out = K.arc_length_resample(P, 5)
    np.testing.assert_allclose(out, [[0, 0], [1, 0], [1, 1], [1, 2], [1, 3]], atol=1e-12)
    np.testing.assert_allclose(K.arc_length_resample(P[:1], 3), np.zeros((3, 2)))


@SETTINGS
@given(P=curves(2, 15), spacing=st.floats(0.05, 3.0))
def test_causal_resampler_emits_points_at_fixed_arc_length(P, spacing):
    r = K.ArcLengthResampler(spacing)
    emitted = np.concatenate([r.push(p) for p in P])
    seg = np.sqrt((np.diff(P, axis=0) ** 2).sum(-1))
    s = np.r_[0.0, np.cumsum(seg)]
    n_expected = int(np.floor(s[-1] / spacing)) + 1
    assert abs(len(emitted) - n_expected) <= 1  # floating point at an exact multiple
    keep = np.r_[True, seg > 0]
    target = np.arange(len(emitted)) * spacing
    ref = np.stack([np.interp(target, s[keep], P[keep, d]) for d in range(2)], 1)
    np.testing.assert_allclose(emitted, ref, atol=1e-9)


def test_causal_resampler_agrees_with_eq11_at_own_length():
    rng = np.random.default_rng(4)
    P = np.cumsum(rng.uniform(0.1, 1, size=(30, 2)), axis=0)
    L = np.sqrt((np.diff(P, axis=0) ** 2).sum(-1)).sum()
    r = K.ArcLengthResampler(L / 19)
    emitted = np.concatenate([r.push(p) for p in P])
    np.testing.assert_allclose(emitted[:19], K.arc_length_resample(P, 20)[:19], atol=1e-9)


# ----------------------------------------------------------------------------- static filter
def test_static_filter_drops_jitter_keeps_motion_and_skips_invalid():
    rng = np.random.default_rng(5)
    T = 200
    pos = np.zeros((T, 2, 2)) + rng.normal(0, 0.002, size=(T, 2, 2))  # jitter < eps / 3
    pos[100:, 1, 0] += np.linspace(0, 3, 100)  # entity 1 moves (0.03 per step) from step 100
    valid = np.ones((T, 2), bool)
    valid[150:160, 1] = False
    keep = K.static_filter(pos, valid, eps=0.015)
    assert keep[0].all() and not keep[1:, 0].any()
    assert not keep[1:100, 1].any() and keep[101:150, 1].all()
    assert not keep[150:160, 1].any()
    filt = K.StaticFilter(2, 0.015)
    np.testing.assert_array_equal(np.array([filt.push(pos[t], valid[t]) for t in range(T)]), keep)


@SETTINGS
@given(seed=st.integers(0, 10_000), n=st.integers(0, 5))
def test_static_filter_many_equals_one_episode_at_a_time(seed, n):
    """The batched filter (TPC's fit) gives each episode the masks of static_filter, episodes of
    different lengths and entity counts, with drifts, jitter and gaps."""
    rng = np.random.default_rng(seed)
    X, V = [], []
    for _ in range(n):
        T, C = int(rng.integers(1, 40)), int(rng.integers(1, 4))
        X.append(np.cumsum(rng.normal(0, 0.01, size=(T, C, 2)), axis=0))
        V.append(rng.random((T, C)) > 0.2)
    got = K.static_filter_many(X, V, eps=0.015)
    assert len(got) == n
    for x, v, keep in zip(X, V, got, strict=True):
        np.testing.assert_array_equal(keep, K.static_filter(x, v, eps=0.015))


def test_scene_frame_batch_equals_stream_and_cancels_shift():
    rng = np.random.default_rng(6)
    pos = rng.normal(size=(20, 3, 2))
    valid = np.ones((20, 3), bool)
    valid[0] = False  # origin comes from step 1
    valid[1, 2] = False
    out = K.to_frame(pos, valid, "scene")
    f = K.SceneFrame("scene")
    np.testing.assert_array_equal(np.array([f.push(pos[t], valid[t]) for t in range(20)]), out)
    np.testing.assert_allclose(K.to_frame(pos + 7.0, valid, "scene")[1:], out[1:], atol=1e-12)
    assert K.to_frame(pos, valid, "image") is pos
    with pytest.raises(ValueError, match="unknown frame"):
        K.SceneFrame("world")


# ----------------------------------------------------------------------------- correlation
@SETTINGS
@given(seed=st.integers(0, 10_000), C=st.integers(2, 5))
def test_prefix_correlations_match_corrcoef_with_pair_masks(seed, C):
    rng = np.random.default_rng(seed)
    T = 30
    pos = rng.normal(size=(T, C, 2))
    valid = rng.random((T, C)) > 0.2
    corr = K.prefix_correlations(pos, valid, reg=1e-12)
    stream = K.RunningCorrelation(C, 1e-12)
    online = np.array([stream.push(pos[t], valid[t]) for t in range(T)])
    np.testing.assert_array_equal(online, corr)  # same operations in the same order
    for i in range(C):
        for j in range(i + 1, C):
            m = valid[:, i] & valid[:, j]
            if m.sum() < 3:
                continue
            ref = 0.5 * sum(np.corrcoef(pos[m, i, d], pos[m, j, d])[0, 1] for d in range(2))
            assert corr[-1, i, j] == pytest.approx(ref, abs=1e-8)
            assert corr[-1, j, i] == pytest.approx(ref, abs=1e-8)


def test_correlation_of_static_entity_is_zero_and_finite():
    T = 40
    pos = np.zeros((T, 3, 2))
    pos[:, 0, 0] = np.linspace(0, 1, T)
    pos[:, 1, 0] = np.linspace(0, 2, T)  # perfectly correlated in x, static in y
    valid = np.ones((T, 3), bool)
    corr = K.prefix_correlations(pos, valid, reg=1e-6)
    assert np.isfinite(corr).all()
    assert corr[-1, 0, 2] == 0.0 and corr[0, 0, 1] == 0.0
    assert corr[-1, 0, 1] == pytest.approx(0.5, abs=1e-4)  # (ρx = 1 + ρy = 0) / 2


def textbook_corr_from_sums(n, si, sii, sij, reg):
    """Eq. 8 from the masked sums with every moment computed from its own sums."""
    nn = np.maximum(n, 1)[..., None]
    mi, mj = si / nn, np.swapaxes(si, -2, -3) / nn
    vi = np.maximum(sii / nn - mi * mi, 0.0)
    vj = np.maximum(np.swapaxes(sii, -2, -3) / nn - mj * mj, 0.0)
    rho = np.clip((sij / nn - mi * mj) / np.sqrt((vi + reg) * (vj + reg)), -1.0, 1.0)
    rho = np.where((n > 0)[..., None], rho, 0.0)
    return 0.5 * (rho[..., 0] + rho[..., 1])


@SETTINGS
@given(seed=st.integers(0, 10_000), C=st.integers(2, 9), p_valid=st.sampled_from([0.7, 1.0]))
def test_running_correlation_is_the_textbook_formula_bit_for_bit(seed, C, p_valid):
    """The stream's sums (all-valid steps take the w = 1 shortcut) and the transposed moments
    of _corr_from_sums give the textbook formula's bits, and the fused ℓ1 pair is both
    functions' bits."""
    rng = np.random.default_rng(seed)
    T = 25
    pos = rng.normal(size=(T, C, 2)) * 0.3 + 0.5
    valid = rng.random((T, C)) < p_valid
    stream = K.RunningCorrelation(C, 1e-3)
    n, si, sii, sij = (np.zeros((C, C, *s)) for s in ((), (2,), (2,), (2,)))
    ref = rng.uniform(-1, 1, size=(C, C))
    for t in range(T):
        got = stream.push(pos[t], valid[t])
        w, a, b, c = K._step_terms(pos[t] - K._CENTRE, valid[t])
        n, si, sii, sij = n + w, si + a, sii + b, sij + c
        np.testing.assert_array_equal(got, textbook_corr_from_sums(n, si, sii, sij, 1e-3))
        l1, shares = K.correlation_l1_both(got, ref)
        assert l1 == K.correlation_l1(got, ref)
        np.testing.assert_array_equal(shares, K.correlation_l1_entities(got, ref))


def test_correlation_l1_upper_triangle():
    a = np.array([[1.0, 0.5, -0.2], [0.5, 1.0, 0.1], [-0.2, 0.1, 1.0]])
    b = np.zeros((3, 3))
    assert K.correlation_l1(a, b) == pytest.approx(0.8)
    assert K.correlation_l1(np.stack([a, b]), np.stack([b, b])).tolist() == pytest.approx([0.8, 0])
