"""Distance kernels shared by TPC (paper B.3) and the trajectory-matching baselines (C.2).

Everything here is plain NumPy (plus ``scipy.spatial.cKDTree``), vectorised over experts, and
written so that a batch computation and its incremental (one step at a time) counterpart perform
the same floating-point operations in the same order; the detectors rely on that to make
``stream()`` reproduce ``score()``.

Kernels:

* causal translation normalisation (:class:`SceneFrame`, :func:`to_frame`);
* causal static-segment filter (:class:`StaticFilter`, :func:`static_filter`), B.3;
* arc-length resampling, offline (:func:`arc_length_resample`, Eq. 11) and causal
  (:class:`ArcLengthResampler`), C.2.1;
* orthogonal point-to-polyline distance: brute force vectorised over experts
  (:func:`point_polyline_distance`) and an exact index over many polylines
  (:class:`PolylineIndex`: a midpoint KD-tree, finished by a ball or by an oriented-box tree
  that keeps the leave-one-out fit from growing as O(K²)), B.3 Eq. 5-6;
* discrete Fréchet dynamic programming, one DP row at a time (:func:`frechet_row`), C.2.2 Eq. 15;
* soft-DTW dynamic programming, one DP row at a time (:func:`soft_dtw_row`), C.2.3 Eq. 18-19;
* pairwise Pearson correlation matrices from running sums (:func:`prefix_correlations`,
  :class:`RunningCorrelation`), B.3 Eq. 8, and their upper-triangle ℓ1 distance (Eq. 9).

All coordinates are 2D; callers pass image-normalised positions (``Episode.normalized_positions``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import chain

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "FRAMES",
    "ArcLengthResampler",
    "PolylineIndex",
    "RunningCorrelation",
    "SceneFrame",
    "StaticFilter",
    "arc_length_resample",
    "correlation_l1",
    "correlation_l1_both",
    "correlation_l1_entities",
    "discrete_frechet",
    "discrete_frechet_matrix",
    "end_effector_mask",
    "frechet_row",
    "norms",
    "pad_last",
    "point_polyline_distance",
    "prefix_correlations",
    "segment_distance",
    "soft_dtw",
    "soft_dtw_matrix",
    "soft_dtw_row",
    "softmin",
    "static_filter",
    "static_filter_many",
    "to_frame",
]


# ----------------------------------------------------------------------------- frames
FRAMES = ("image", "scene", "objects")

#: Entities whose name contains this are end effectors (as :mod:`watchdog.evaluation.localisation`).
END_EFFECTOR = "gripper"


def end_effector_mask(names: Sequence[str]) -> np.ndarray:
    """(C,) True for the end effectors among entity ``names`` (the ``"objects"`` frame)."""
    return np.array([END_EFFECTOR in n for n in names], dtype=bool)


class SceneFrame:
    """Causal coordinate frame for the C entities of one episode.

    ``"image"`` leaves positions as they are (the paper's absolute image coordinates).
    ``"scene"`` subtracts the centroid of the entities valid at the first step where any entity
    is valid, fixed from then on: a global workspace shift between episodes cancels, while the
    placement of each entity relative to the initial scene is kept. Steps before that origin is
    known have no valid entity and are passed through unchanged.
    ``"objects"`` (issue #17) takes that origin over the manipulated objects only (the entities
    not in ``end_effector``, valid at the first step where one is) and subtracts it from them
    only; the end effectors stay in image coordinates. Why: the end effector's reference is the
    robot base, which is fixed to the camera in the nominal data, while the objects' is the
    table. With ``"scene"`` the end effector is measured from the centroid of randomly placed
    objects (noise), and under a camera shift it moves by a different parallax than the table
    plane, since it works above it: both showed as false alarms on camera-shift episodes of
    table setting (docs/sensitivity.md).

    Args:
        frame: One of :data:`FRAMES`.
        end_effector: (C,) bool, the entities the ``"objects"`` frame leaves in image
            coordinates (required for it; :func:`end_effector_mask`).

    Shapes::

        push: positions (C, 2), valid (C,) -> (C, 2)
    """

    def __init__(self, frame: str, end_effector: np.ndarray | None = None) -> None:
        if frame not in FRAMES:
            raise ValueError(f"unknown frame {frame!r}; known: {', '.join(FRAMES)}")
        if frame == "objects" and end_effector is None:
            raise ValueError("frame 'objects' needs the end-effector mask")
        self.frame = frame
        self.moved = None if frame != "objects" else ~np.asarray(end_effector, dtype=bool)
        self.origin: np.ndarray | None = None

    def push(self, positions: np.ndarray, valid: np.ndarray) -> np.ndarray:
        if self.frame == "image":
            return positions
        anchor = valid if self.moved is None else valid & self.moved
        if self.origin is None and anchor.any():
            self.origin = positions[anchor].mean(axis=0)
        if self.origin is None:
            return positions
        if self.moved is None:
            return positions - self.origin
        out = np.array(positions, dtype=np.float64)
        out[self.moved] -= self.origin
        return out


def to_frame(
    positions: np.ndarray, valid: np.ndarray, frame: str, end_effector: np.ndarray | None = None
) -> np.ndarray:
    """Batch form of :class:`SceneFrame`: (T, C, 2), (T, C) -> (T, C, 2)."""
    f = SceneFrame(frame, end_effector)
    if frame == "image":
        return positions
    out = np.array(positions, dtype=np.float64)
    anchor = valid if f.moved is None else valid & f.moved[None, :]
    rows = np.flatnonzero(anchor.any(axis=1))
    if rows.size:
        t0 = int(rows[0])
        f.push(out[t0], valid[t0])
        assert f.origin is not None
        if f.moved is None:
            out[t0:] -= f.origin
        else:
            out[t0:, f.moved] -= f.origin
    return out


# ----------------------------------------------------------------------------- static filter
class StaticFilter:
    """Causal static-segment filter for C entities (paper B.3, "filtered to remove static segments").

    Step t of entity c is *kept* (moving) when the entity is valid and either it is its first valid
    step, or its position moved at least ``eps`` away from the last kept position (the anchor).
    The decision uses steps <= t only. Anchoring on the last kept point (instead of comparing
    consecutive steps) makes slow drifts register once they add up to ``eps``, while tracker
    jitter of amplitude < ``eps`` never does. Invalid (forward-filled) steps are never kept and do
    not move the anchor.

    Shapes::

        push: positions (C, 2), valid (C,) -> keep (C,) bool
    """

    def __init__(self, n_entities: int, eps: float) -> None:
        self.eps = float(eps)
        self.anchor = np.zeros((n_entities, 2))  # (C, 2)
        self.started = np.zeros(n_entities, dtype=bool)  # (C,)

    def push(self, positions: np.ndarray, valid: np.ndarray) -> np.ndarray:
        diff = positions - self.anchor  # (C, 2)
        dist = np.sqrt(diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1])  # (C,)
        keep = valid & (~self.started | (dist >= self.eps))
        np.copyto(self.anchor, positions, where=keep[:, None])
        self.started |= keep
        return keep


def static_filter(positions: np.ndarray, valid: np.ndarray, eps: float) -> np.ndarray:
    """Batch form of :class:`StaticFilter`: (T, C, 2), (T, C) -> keep mask (T, C)."""
    T, C = valid.shape
    filt = StaticFilter(C, eps)
    keep = np.zeros((T, C), dtype=bool)
    for t in range(T):
        keep[t] = filt.push(positions[t], valid[t])
    return keep


def static_filter_many(
    positions: Sequence[np.ndarray], valid: Sequence[np.ndarray], eps: float
) -> list[np.ndarray]:
    """:func:`static_filter` of many episodes at once: one pass over the longest T with every
    episode's entities side by side, instead of one Python step per episode and step.

    The filter is per entity, so the episodes' entities run as one (Σ C) row; a shorter
    episode is padded with invalid steps, which are never kept and never move the anchor. The
    same float operations per element, so the masks are those of :func:`static_filter`.

    Shapes: positions[k] (T_k, C_k, 2), valid[k] (T_k, C_k) -> keep[k] (T_k, C_k).
    """
    if len(positions) == 0:
        return []
    T = max(len(v) for v in valid)
    widths = [v.shape[1] for v in valid]
    P = np.zeros((T, sum(widths), 2))
    V = np.zeros((T, sum(widths)), dtype=bool)
    col = 0
    for x, v in zip(positions, valid, strict=True):
        P[: len(v), col : col + v.shape[1]] = x
        V[: len(v), col : col + v.shape[1]] = v
        col += v.shape[1]
    keep = static_filter(P, V, eps)
    out, col = [], 0
    for v in valid:
        out.append(keep[: len(v), col : col + v.shape[1]])
        col += v.shape[1]
    return out


# ----------------------------------------------------------------------------- arc length
def norms(d: np.ndarray) -> np.ndarray:
    """Euclidean norms of 2-d vectors, (..., 2) -> (...): ``sqrt(x² + y²)``, the float ops of
    ``np.linalg.norm(d, axis=-1)`` in fewer calls (it runs in per-step paths)."""
    return np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])


def arc_length_resample(points: np.ndarray, n: int) -> np.ndarray:
    """Resample a polyline uniformly in normalised arc length (paper C.2.1, Eq. 11).

    ``s_i = sum_{j<=i} |p_j - p_{j-1}|``, ``s̄ = s / s_N``, ``p̃_τ = f((τ-1)/(n-1))`` with ``f`` the
    linear interpolant. A polyline of zero length (or a single point) resamples to ``n`` copies
    of its first point.

    Shapes::

        points (N, 2), N >= 1  ->  (n, 2)
    """
    points = np.asarray(points, dtype=np.float64)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if len(points) == 0:
        raise ValueError("cannot resample an empty polyline")
    seg = norms(np.diff(points, axis=0))  # (N-1,)
    # Zero-length segments (repeated points) would give np.interp repeated abscissae; drop them.
    points = points[np.r_[True, seg > 0]]
    s = np.concatenate([[0.0], np.cumsum(seg[seg > 0])])  # (N',)
    if s[-1] <= 0.0:
        return np.repeat(points[:1], n, axis=0)
    u = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    sbar = s / s[-1]
    return np.stack([np.interp(u, sbar, points[:, 0]), np.interp(u, sbar, points[:, 1])], axis=1)


class ArcLengthResampler:
    """Causal arc-length resampler: emits the point at arc length ``k * spacing``, k = 0, 1, ...

    Fed the kept (moving) points of one entity one at a time, it returns the resampled points
    that became known, i.e. whose arc length is at most the arc length travelled so far. An
    emitted point never changes afterwards, so the resampled sequence of a prefix is a prefix of
    the resampled sequence (what makes AP-RMS / AP-Fréchet prefix invariant). The first pushed
    point is emitted as the point at arc length 0.

    Shapes::

        push: point (2,) -> emitted (m, 2), m >= 0
    """

    def __init__(self, spacing: float) -> None:
        if not spacing > 0:
            raise ValueError(f"spacing must be > 0, got {spacing}")
        self.spacing = float(spacing)
        self.last: np.ndarray | None = None
        self.s = 0.0
        self.next_k = 0

    def push(self, point: np.ndarray) -> np.ndarray:
        point = np.asarray(point, dtype=np.float64)
        if self.last is None:
            self.last = point.copy()
            self.next_k = 1
            return point[None].copy()
        d = point - self.last
        seg = float(np.sqrt(d[0] * d[0] + d[1] * d[1]))
        s_new = self.s + seg
        out = []
        while self.next_k * self.spacing <= s_new and seg > 0.0:
            u = (self.next_k * self.spacing - self.s) / seg
            out.append(self.last + u * d)
            self.next_k += 1
        self.last = point.copy()
        self.s = s_new
        return np.array(out).reshape(-1, 2)


# ----------------------------------------------------------------------------- polylines
def pad_last(seqs: Sequence[np.ndarray], length: int | None = None) -> np.ndarray:
    """Stack (L_k, 2) sequences into (K, L, 2), padding each with copies of its last point.

    Repeating the last vertex adds zero-length segments, which change no point-to-polyline
    distance, and repeating the last point of a curve changes no discrete Fréchet distance.
    """
    L = max(len(s) for s in seqs) if length is None else length
    out = np.empty((len(seqs), L, 2))
    for k, s in enumerate(seqs):
        n = min(len(s), L)
        out[k, :n] = s[:n]
        out[k, n:] = s[n - 1]
    return out


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance from points ``p`` to segments [a, b] (broadcasting, last axis = 2).

    The orthogonal projection onto the segment's line is clamped to the segment; a degenerate
    segment (a == b) gives the point distance.
    """
    ab = b - a
    ap = p - a
    den = ab[..., 0] * ab[..., 0] + ab[..., 1] * ab[..., 1]
    num = ap[..., 0] * ab[..., 0] + ap[..., 1] * ab[..., 1]
    t = np.clip(
        np.divide(num, den, out=np.zeros(np.broadcast(num, den).shape), where=den > 0), 0, 1
    )
    dx = ap[..., 0] - t * ab[..., 0]
    dy = ap[..., 1] - t * ab[..., 1]
    return np.sqrt(dx * dx + dy * dy)


def _packed_distance(px: np.ndarray, py: np.ndarray, G: np.ndarray) -> np.ndarray:
    """:func:`segment_distance` of points (px, py) to segments G (..., >= 5) = ax, ay, abx,
    aby, den (``ab = b - a``, ``den = |ab|²``, precomputed by :class:`PolylineIndex`).

    The same floating-point operations on the same values, in the same order, so the same
    bits; fewer NumPy calls (in place where an intermediate is not needed again).
    """
    apx = px - G[..., 0]
    apy = py - G[..., 1]
    abx, aby, den = G[..., 2], G[..., 3], G[..., 4]
    num = apx * abx
    num += apy * aby
    t = np.divide(num, den, out=np.zeros(num.shape), where=den > 0)
    np.maximum(t, 0.0, out=t)  # np.clip(t, 0, 1) without its Python wrapper
    np.minimum(t, 1.0, out=t)
    dx = t * abx
    np.subtract(apx, dx, out=dx)
    dy = t * aby
    np.subtract(apy, dy, out=dy)
    dx *= dx
    dy *= dy
    dx += dy
    return np.sqrt(dx, out=dx)


def point_polyline_distance(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Orthogonal point-to-polyline distance ``d(p, V)`` of every point to every polyline (Eq. 5).

    Brute force, vectorised over experts: the reference the exact index is tested against.
    Polylines of different lengths are padded with :func:`pad_last`.

    Shapes::

        points (N, 2), vertices (K, L, 2)  ->  (N, K)
    """
    points = np.asarray(points, dtype=np.float64)
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.shape[1] == 1:
        a = b = vertices  # (K, 1, 2): single points
    else:
        a, b = vertices[:, :-1], vertices[:, 1:]  # (K, L-1, 2)
    d = segment_distance(points[:, None, None, :], a[None], b[None])  # (N, K, L-1)
    return d.min(axis=-1)


class PolylineIndex:
    """Exact nearest-segment distance over many polylines, grouped by entity.

    Segments are indexed by their midpoints in a KD-tree; for a query point ``p`` the ``k``
    nearest midpoints give candidate segments and an upper bound ``U`` on the distance. Every
    other segment s has ``d(p, s) >= |p - m_s| - h_s >= d_k - h_max`` (``d_k`` the k-th midpoint
    distance, ``h_max`` the largest half-length), so ``U <= d_k - h_max`` certifies ``U`` as the
    exact minimum. Inside a bundle of K polylines (every leave-one-out query of the fit, and
    nominal test points) that certificate fails: the nearest other polyline is ~w/K away (w the
    bundle width), far below ``h_max``. Such points are finished exactly either by one ball
    query of radius ``U + h_max`` (stream steps of an index of at most ``BALL_MAX_SEGMENTS``:
    few points, two calls; it holds ~K h_max / w polylines) or else by :class:`_OBBTree`, whose
    oriented boxes are thin across a bundle (docs/performance.md has the K-curve). Points whose k candidates are all
    inadmissible are re-queried with 4x more neighbours, up to all segments. Whichever path
    runs, the result is the minimum of :func:`segment_distance` over the admissible segments,
    so it is the same number (bit for bit). Long segments are split (collinearly, so the
    polyline is unchanged) to keep ``h_max`` small. A stream step's few points go through
    :meth:`query_few` first, whose cell grid (:class:`_CellGrid`) settles most of them with
    one contiguous block of candidates and no tree query.

    Groups (one per entity) share one tree: group g is shifted by ``g * GROUP_SPACING`` in x, so
    one query serves all entities of a step; candidates of another group are masked out, so the
    result stays exact even for points far outside the image. ``owner`` (expert id) lets the
    leave-one-out statistics exclude a query point's own expert.

    Shapes::

        a, b (S, 2) segment end points; group, owner (S,) int
        query: points (N, 2), group (N,), exclude (N,) | None  ->  (N,) distances (inf if no
            admissible segment exists)
    """

    GROUP_SPACING = 100.0

    def __init__(
        self,
        a: np.ndarray,
        b: np.ndarray,
        group: np.ndarray,
        owner: np.ndarray | None = None,
        k: int = 8,
    ) -> None:
        self.a = np.ascontiguousarray(a, dtype=np.float64)
        self.b = np.ascontiguousarray(b, dtype=np.float64)
        self.group = np.asarray(group, dtype=np.int64)
        self.owner = (
            np.full(len(self.a), -1, np.int64) if owner is None else np.asarray(owner, np.int64)
        )
        if len(self.a) == 0:
            raise ValueError("PolylineIndex needs at least one segment")
        self.k = int(k)
        # Everything a candidate test reads, one gather per batch (the stream's queries are a
        # few points: per-call overhead, not arithmetic, is their cost). ab and den are the
        # values segment_distance computes from a, b (same operations), so distances are the
        # same bits; group and owner are small integers, exact in float64.
        ab = self.b - self.a
        self._seg = np.column_stack(
            [self.a, ab, ab[:, 0] * ab[:, 0] + ab[:, 1] * ab[:, 1], self.group, self.owner]
        ).astype(np.float64)  # (S, 7): ax, ay, abx, aby, den, group, owner
        mid = 0.5 * (self.a + self.b)  # (S, 2)
        self.h_max = float(0.5 * norms(self.b - self.a).max())
        mid[:, 0] += self.group * self.GROUP_SPACING
        self._tree = cKDTree(mid, leafsize=16, balanced_tree=False, compact_nodes=False)
        self._boxes: _OBBTree | None = None  # built by the first large query (_refine)
        self._grid: _CellGrid | None = None  # built by prepare_few / the first query_few
        self._grid_built = False

    @classmethod
    def from_polylines(
        cls,
        polylines: Sequence[np.ndarray],
        group: Sequence[int],
        owner: Sequence[int] | None = None,
        max_segment: float | None = None,
        k: int = 8,
    ) -> PolylineIndex:
        """Build from (L_i, 2) vertex arrays (L_i >= 1; a single vertex is a point).

        ``max_segment`` splits longer segments into equal collinear pieces; by default twice the
        median non-zero segment length.
        """
        owner = list(range(len(polylines))) if owner is None else list(owner)
        segs_a, segs_b, lens = [], [], []
        for v in polylines:
            v = np.asarray(v, dtype=np.float64).reshape(-1, 2)
            if len(v) == 1:
                segs_a.append(v)
                segs_b.append(v)
            else:
                segs_a.append(v[:-1])
                segs_b.append(v[1:])
            lens.append(norms(segs_b[-1] - segs_a[-1]))
        all_len = np.concatenate(lens)
        if max_segment is None:
            nz = all_len[all_len > 0]
            max_segment = 2.0 * float(np.median(nz)) if nz.size else 1.0
        A, B, G, W = [], [], [], []
        for a, b, ln, g, o in zip(segs_a, segs_b, lens, group, owner, strict=True):
            n_piece = np.maximum(1, np.ceil(ln / max_segment)).astype(np.int64)  # (L,)
            rep = np.repeat(np.arange(len(a)), n_piece)
            j = np.arange(len(rep)) - np.repeat(np.cumsum(n_piece) - n_piece, n_piece)
            f0 = (j / n_piece[rep])[:, None]
            f1 = ((j + 1) / n_piece[rep])[:, None]
            d = b[rep] - a[rep]
            A.append(a[rep] + f0 * d)
            B.append(np.where(f1 >= 1.0, b[rep], a[rep] + f1 * d))
            G.append(np.full(len(rep), g))
            W.append(np.full(len(rep), o))
        return cls(np.concatenate(A), np.concatenate(B), np.concatenate(G), np.concatenate(W), k)

    @property
    def n_segments(self) -> int:
        return len(self.a)

    def query(
        self, points: np.ndarray, group: np.ndarray, exclude: np.ndarray | None = None
    ) -> np.ndarray:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        group = np.asarray(group, dtype=np.int64).reshape(-1)
        out = np.full(len(points), np.inf)
        for lo in range(0, len(points), self.CHUNK):
            sl = slice(lo, lo + self.CHUNK)
            ex = None if exclude is None else np.asarray(exclude, np.int64).reshape(-1)[sl]
            out[sl] = self._query_chunk(points[sl], group[sl], ex)
        return out

    #: Cell side of the stream's grid, in units of h_max: ~100 candidates per cell at K = 100
    #: experts and ~1,000 at K = 1,000 on the benchmark task, 90 % and 99 % of its stream
    #: points answered by their cell alone (docs/performance.md). Only the speed depends on it.
    GRID_CELL = 1.0

    def prepare_few(self) -> None:
        """Build the cell grid of :meth:`query_few` now (a stream's constructor), not at its
        first step. None when every segment is a point (no cell side to derive)."""
        if not self._grid_built:
            cell = self.GRID_CELL * self.h_max
            self._grid = (
                _CellGrid(self.a, self.b, self.group, self._seg, cell) if cell > 0 else None
            )
            self._grid_built = True

    def query_few(self, points: np.ndarray, group: np.ndarray) -> np.ndarray:
        """:meth:`query` (no exclusion) of a few points, one stream step's kept entities.

        First the point's grid cell (:class:`_CellGrid`): the minimum over the segments that
        reach into it is exact when it is at most the point's distance to the cell's border
        (the nearest segment then lies inside the cell), which holds for points inside a bundle
        of experts: one contiguous candidate block, no tree query. Within that minimum of a
        border (and under a cell side), the neighbour cells it may reach are added and the
        minimum is again exact. Otherwise the ball or the box tree finishes the point with that
        minimum as its upper bound (an admissible distance, as the k-nearest bound); a point
        with no cell (outside the experts' cells) takes the k-nearest path of
        :meth:`_query_chunk`. Every path returns the minimum of the same
        :func:`segment_distance` values over the admissible segments, so the same bits. The
        per-point bookkeeping is Python float arithmetic (IEEE double, as NumPy's): with one
        or two points a step, NumPy's per-call overhead would dominate it.
        ``points`` (N, 2) float64, ``group`` (N,) int64 -> (N,).
        """
        self.prepare_few()
        grid = self._grid
        if grid is None:
            return self._query_knn_few(points, group)
        n = len(points)
        U = np.empty(n)
        rows, cell, runs = grid.rows, grid.cell, grid.runs
        ox, oy = grid.ox, grid.oy
        rest: list[int] = []  # no cell: the k-nearest path
        finish: list[int] = []  # a cell's minimum, not certified: the ball or the box tree
        for i, ((px, py), g) in enumerate(zip(points.tolist(), group.tolist(), strict=True)):
            fx, fy = (px - ox) / cell, (py - oy) / cell
            if not (math.isfinite(fx) and math.isfinite(fy)):
                rest.append(i)
                continue
            cx, cy = math.floor(fx), math.floor(fy)
            run = runs.get((g, cx, cy))
            if run is None:
                rest.append(i)
                continue
            m = float(_packed_distance(px, py, rows[run[0] : run[1]]).min())
            lx, ly = ox + cx * cell, oy + cy * cell  # the cell's lower corner
            tol = 1e-9 * (1.0 + max(abs(px), abs(py)))  # rounding margin, as _refine's
            if m > min(px - lx, lx + cell - px, py - ly, ly + cell - py) - tol:
                r = m + tol
                if r <= cell:  # the disk of radius m reaches the neighbours within r only
                    sx = [0] + [-1] * (px - lx <= r) + [1] * (lx + cell - px <= r)
                    sy = [0] + [-1] * (py - ly <= r) + [1] * (ly + cell - py <= r)
                    for dx in sx:
                        for dy in sy:
                            nb = runs.get((g, cx + dx, cy + dy)) if dx or dy else None
                            if nb is not None:
                                d = _packed_distance(px, py, rows[nb[0] : nb[1]]).min()
                                m = min(m, float(d))
                else:
                    finish.append(i)
            U[i] = m
        if finish:
            idx = np.array(finish)
            if self.n_segments > self.BALL_MAX_SEGMENTS:
                U[idx] = self._refine(points[idx], group[idx], None, U[idx], start=True)
            else:
                q = points[idx].copy()
                q[:, 0] += group[idx] * self.GROUP_SPACING
                U[idx] = self._ball(points[idx], q, group[idx], None, U[idx])
        if rest:
            idx = np.array(rest)
            U[idx] = self._query_knn_few(points[idx], group[idx])
        return U

    def _query_knn_few(self, points: np.ndarray, group: np.ndarray) -> np.ndarray:
        """:meth:`query` (no exclusion) of a few points that the cell grid did not answer.

        The same candidates, certificate and finish as :meth:`_query_chunk`, in fewer NumPy
        calls: the k nearest midpoints are tested as one (N, k) block (no row index), the
        ball's lists are joined in C. ``points`` (N, 2) float64, ``group`` (N,) int64 -> (N,).
        """
        n, S = len(points), self.n_segments
        k = min(self.k, S)
        q = points.copy()
        q[:, 0] += group * self.GROUP_SPACING
        dmid, idx = self._tree.query(q, k=k)
        dmid, idx = dmid.reshape(n, k), idx.reshape(n, k)
        G = self._seg[idx]  # (N, k, 7)
        d = _packed_distance(points[:, 0:1], points[:, 1:2], G)  # (N, k)
        d[G[..., 5] != group[:, None]] = np.inf
        U = d.min(axis=1)
        if k >= S:
            return U
        done = U <= dmid[:, -1] - self.h_max
        if done.all():
            return U
        fin = np.isfinite(U)
        refine = np.flatnonzero(~done & fin)
        if refine.size:
            if S > self.BALL_MAX_SEGMENTS:
                U[refine] = self._refine(points[refine], group[refine], None, U[refine], start=True)
            else:
                U[refine] = self._ball(points[refine], q[refine], group[refine], None, U[refine])
        wide = ~done & ~fin  # no admissible candidate among the k: the general path widens k
        if wide.any():
            U[wide] = self._query_chunk(points[wide], group[wide], None)
        return U

    CHUNK = 4096
    #: Uncertified points per chunk up to which the ball, not the box tree, finishes a query.
    SMALL = 64
    #: Indexes larger than this finish even small batches in the box tree. Measured before the
    #: cell grid, per stream step (thread CPU, T = 600, C = 8): the ball ~0.12 ms at K = 100
    #: experts (S ~ 63 k segments) and ~0.55 ms at K = 1,000 (S ~ 630 k), the tree ~0.24 and
    #: ~0.32 ms. Now only the points query_few's grid does not settle take either. Only the
    #: speed depends on it (docs/performance.md).
    BALL_MAX_SEGMENTS = 250_000

    def _candidates(
        self, p: np.ndarray, g: np.ndarray, ex: np.ndarray | None, rows: np.ndarray, idx: np.ndarray
    ) -> np.ndarray:
        """Exact distances of points p[rows] to segments idx, inf where not admissible."""
        G = self._seg[idx]  # (m, 7)
        pr = p[rows]
        d = _packed_distance(pr[:, 0], pr[:, 1], G)
        bad = G[:, 5] != g[rows]
        if ex is not None:
            bad |= G[:, 6] == ex[rows]
        d[bad] = np.inf
        return d

    def _query_chunk(self, p: np.ndarray, g: np.ndarray, ex: np.ndarray | None) -> np.ndarray:
        n, S = len(p), self.n_segments
        q = p.copy()
        q[:, 0] += g * self.GROUP_SPACING
        out = np.full(n, np.inf)
        todo = np.arange(n)
        k = min(self.k, S)
        while todo.size:
            # 1. k nearest midpoints: an upper bound U, exact when U <= d_k - h_max.
            dmid, idx = self._tree.query(q[todo], k=k)
            dmid, idx = dmid.reshape(len(todo), k), idx.reshape(len(todo), k)
            rows = np.repeat(np.arange(len(todo)), k)
            d = self._candidates(
                p[todo], g[todo], None if ex is None else ex[todo], rows, idx.ravel()
            )
            U = d.reshape(len(todo), k).min(axis=1)
            done = np.ones(len(todo), bool) if k >= S else U <= dmid[:, -1] - self.h_max
            out[todo[done]] = U[done]
            # 2. finite but uncertified U (the rule inside a bundle of polylines). A ball of
            # radius U + h_max holds every closer segment, but ~K h_max / w of them in a
            # bundle of K polylines of width w; the box tree's work per point grows far more
            # slowly with K. The ball stays for small batches (one stream step) of a small
            # index, where two calls beat the tree's per-level overhead. Both give the exact
            # minimum.
            refine = ~done & np.isfinite(U)
            if refine.any():
                sub = todo[refine]
                ex_sub = None if ex is None else ex[sub]
                if len(sub) > self.SMALL or self.n_segments > self.BALL_MAX_SEGMENTS:
                    out[sub] = self._refine(p[sub], g[sub], ex_sub, U[refine].copy())
                else:
                    out[sub] = self._ball(p[sub], q[sub], g[sub], ex_sub, U[refine])
            # 3. no admissible candidate among the k (all of another owner): widen k.
            todo = todo[~done & ~np.isfinite(U)]
            k = min(4 * k, S)
        return out

    def _ball(
        self, p: np.ndarray, q: np.ndarray, g: np.ndarray, ex: np.ndarray | None, U: np.ndarray
    ) -> np.ndarray:
        """Exact minima (N,) from one ball query of radius U + h_max around the shifted q.

        The lists come unsorted (the minimum does not depend on the order) and are joined by
        ``itertools.chain`` in C, not a Python generator.
        """
        r = U + self.h_max + 1e-9
        if len(p) == 1:
            flat = np.array(
                self._tree.query_ball_point(q[0], r[0], return_sorted=False), dtype=np.intp
            )
            d = self._candidates(p, g, ex, np.zeros(len(flat), np.intp), flat)
            return np.array([d.min() if d.size else np.inf])
        lists = self._tree.query_ball_point(q, r, return_sorted=False)
        lens = np.fromiter(map(len, lists), np.intp, count=len(p))
        flat = np.fromiter(chain.from_iterable(lists), np.intp, count=int(lens.sum()))
        rows = np.repeat(np.arange(len(p)), lens)
        best = np.full(len(p), np.inf)
        np.minimum.at(best, rows, self._candidates(p, g, ex, rows, flat))
        return best

    def _refine(
        self,
        p: np.ndarray,
        g: np.ndarray,
        ex: np.ndarray | None,
        U: np.ndarray,
        start: bool = False,
    ) -> np.ndarray:
        """Exact minima (N,) given upper bounds U (N,) that are admissible distances.

        Level by level, a (point, node) pair survives while the distance to the node's box is
        at most the point's current U (plus a rounding margin: a box bound computed in floating
        point may exceed the true distance by a few ulps); leaves give exact distances that
        lower U for the levels below. The minimum is taken over ``segment_distance`` values,
        so it is the same number whichever candidates were visited.

        ``start``: begin at the tree's ``start_level`` with every node of the point's group
        there, not at the root: for a few points (a stream step) one vectorised box test
        replaces as many levels of per-call overhead. Skipping the upper levels' pruning only
        adds candidates, so the minimum is the same.
        """
        if self._boxes is None:
            self._boxes = _OBBTree(self.a, self.b, self.group)
        tree = self._boxes
        tol = 1e-9 * (1.0 + np.abs(p).max(axis=1))  # (N,)
        level = tree.start_level if start else 0
        first, count = tree.group_nodes(level, g)
        qi = np.flatnonzero((count > 0) & np.isfinite(U))
        if level == 0:
            node = first[qi]
        else:
            node = _expand(first[qi], count[qi])
            qi = np.repeat(qi, count[qi])
        px, py = p[:, 0], p[:, 1]
        b2 = U + tol
        b2 *= b2  # (U + tol)², recomputed where a leaf lowers U
        FAN = tree.FAN
        for box_l, tab_l, has_leaf in tree.packed[level:]:
            if not qi.size:
                break
            box = box_l[node]  # (m, 6)
            x, y = px[qi], py[qi]  # (m,)
            c, s = box[:, 0], box[:, 1]
            pu = x * c
            pu += y * s
            pv = y * c
            pv -= x * s
            du = np.maximum(np.maximum(box[:, 2] - pu, pu - box[:, 3]), 0.0)
            dv = np.maximum(np.maximum(box[:, 4] - pv, pv - box[:, 5]), 0.0)
            du *= du
            dv *= dv
            du += dv
            ok = du <= b2[qi]
            qi = qi[ok]
            tab = tab_l[node[ok]]  # (m, FAN + LEAF): children (next level), then segments
            if has_leaf:
                r, j = np.nonzero(tab[:, FAN:] >= 0)  # leaves; all -1 for inner nodes
                if r.size:
                    rows = qi[r]
                    np.minimum.at(U, rows, self._candidates(p, g, ex, rows, tab[r, FAN + j]))
                    b2 = U + tol
                    b2 *= b2
            r, j = np.nonzero(tab[:, :FAN] >= 0)  # children; all -1 for leaves
            qi, node = qi[r], tab[r, j]
        return U


# ----------------------------------------------------------------------------- cell grid
class _CellGrid:
    """Uniform grid over the segments of every group: cell -> the segments reaching into it.

    A segment is listed in every cell its bounding box overlaps (a superset of the cells it
    crosses), per group. For a point p of group g in cell c, let m be the minimum distance to
    c's segments and b the distance from p to c's border: if m <= b, every segment at distance
    <= m from p has a point inside c, so it is listed in c, and m is the exact minimum over the
    group. Inside a bundle of K polylines the nearest one is ~w/K away (w the bundle's width),
    far closer than a border, so the certificate holds for most stream points, with ~K (1 +
    cell / segment length) candidates and no tree query. The cell side is at least a segment
    half-length (h_max), so a segment spans at most 3 x 3 cells.

    Shapes::

        a, b (S, 2), group (S,), packed (S, >= 5) the index's segment table; cell > 0 ->
        rows (E, 5) candidate rows (ax, ay, abx, aby, den), cell by cell; runs: (group, cx,
        cy) -> (first, end) of that cell's rows
    """

    def __init__(
        self, a: np.ndarray, b: np.ndarray, group: np.ndarray, packed: np.ndarray, cell: float
    ) -> None:
        if not cell > 0:
            raise ValueError(f"cell side must be > 0, got {cell}")
        lo, hi = np.minimum(a, b), np.maximum(a, b)  # (S, 2) bounding boxes
        self.cell = float(cell)
        self.ox, self.oy = float(lo[:, 0].min()), float(lo[:, 1].min())
        origin = np.array([self.ox, self.oy])
        i0 = np.floor((lo - origin) / self.cell).astype(np.int64)  # (S, 2)
        i1 = np.floor((hi - origin) / self.cell).astype(np.int64)
        wx, wy = i1[:, 0] - i0[:, 0] + 1, i1[:, 1] - i0[:, 1] + 1
        n = wx * wy  # (S,) cells per segment
        seg = np.repeat(np.arange(len(a)), n)
        k = np.arange(len(seg)) - np.repeat(np.cumsum(n) - n, n)
        cx, cy = i0[seg, 0] + k % wx[seg], i0[seg, 1] + k // wx[seg]
        g = np.asarray(group, np.int64)[seg]
        order = np.lexsort((cx, cy, g))
        g, cx, cy = g[order], cx[order], cy[order]
        # The candidate rows copied cell by cell: a cell's candidates are one contiguous run,
        # read sequentially. Gathering them from the index's table instead (ids scattered over
        # all experts) cost ~5x more per candidate at K = 1,000 (cache misses).
        self.rows = np.ascontiguousarray(packed[seg[order], :5])  # (E, 5)
        new = np.flatnonzero(
            np.r_[True, (g[1:] != g[:-1]) | (cx[1:] != cx[:-1]) | (cy[1:] != cy[:-1])]
        )
        end = np.r_[new[1:], len(g)]
        self.runs: dict[tuple[int, int, int], tuple[int, int]] = dict(
            zip(
                zip(g[new].tolist(), cx[new].tolist(), cy[new].tolist(), strict=True),
                zip(new.tolist(), end.tolist(), strict=True),
                strict=True,
            )
        )


# ----------------------------------------------------------------------------- segment tree
def _expand(start: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Concatenated ranges ``[start_i, start_i + count_i)``: (n,), (n,) -> (Σ count,)."""
    total = int(count.sum())
    offs = np.repeat(start - (np.cumsum(count) - count), count)
    return offs + np.arange(total)


def _range_sums(x: np.ndarray, starts: np.ndarray, ufunc: np.ufunc = np.add) -> np.ndarray:
    """``ufunc.reduceat`` over contiguous, non-empty ranges beginning at ``starts``."""
    return ufunc.reduceat(x, starts, axis=0)


class _OBBTree:
    """Oriented-bounding-box tree over segments: exact pruning that does not grow with K.

    Why not the midpoint KD-tree alone: its certificate ``|p - m_s| - h_max`` is loose by a
    segment half-length. Inside a bundle of K nominal polylines (the leave-one-out queries of
    Eq. 6, and every nominal test point) the nearest other polyline is ~w/K away (w the bundle
    width) while h_max is fixed, so the ball that certifies it holds ~K h_max / w polylines: a
    query is O(K) and the fit O(K^2). Here every node bounds its segments by a box aligned with
    their mean direction; in a bundle the boxes are thin across the bundle, so a query visits
    the O(1) nodes within its distance on O(log S) levels.

    Each group (entity) is its own tree. A node holds a contiguous run of ``perm`` and is split
    into up to ``FAN`` quantile slabs along its box axis (along or across the segments) whose
    split gives the smaller total child box area; runs of at most ``LEAF`` segments are leaves.

    Shapes::

        a, b (S, 2); group (S,) -> levels of nodes: box (n, 6) = cos, sin, lo_u, hi_u, lo_v,
        hi_v (u = (cos, sin) the box axis, v its normal); start, size (n,) the run in ``perm``;
        child (n,) first child in the next level (-1 for a leaf), n_child (n,)
    """

    FAN = 8
    LEAF = 2

    def __init__(self, a: np.ndarray, b: np.ndarray, group: np.ndarray) -> None:
        self.perm = np.argsort(group, kind="stable")
        g = group[self.perm]
        roots = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
        self.root_group = g[roots]  # (n_roots,) sorted group ids
        self.a, self.b = a, b
        self.levels: list[dict[str, np.ndarray]] = []
        start, size = roots, np.diff(np.r_[roots, len(g)])
        while start.size:
            box = self._boxes(start, size)
            split = size > self.LEAF
            child = np.full(len(start), -1, np.int64)
            n_child = np.zeros(len(start), np.int64)
            cs, cz, cn = self._split(start[split], size[split], box[split])
            n_child[split] = cn
            child[split] = np.cumsum(cn) - cn
            self.levels.append(
                {"box": box, "start": start, "size": size, "child": child, "n_child": n_child}
            )
            start, size = cs, cz
        # The traversal's form: per level the boxes and one -1-padded table of each node's
        # children (next level) and, for leaves, segments; two gathers per level.
        self.packed = [self._tables(lv) for lv in self.levels]
        # Nodes of each level are in group order (roots are sorted, children follow their
        # parents): per level the group of every node, for group_nodes.
        self.node_group = [g[lv["start"]] for lv in self.levels]
        # The deepest level above which no node is a leaf and whose largest group has at most
        # START_NODES nodes: where a few-point query starts (_refine's start).
        self.start_level = 0
        for lvl in range(1, len(self.levels)):
            if (self.levels[lvl - 1]["n_child"] == 0).any():
                break
            if np.bincount(self.node_group[lvl]).max() > self.START_NODES:
                break
            self.start_level = lvl

    #: Largest number of one group's nodes a few-point query starts from (see start_level).
    START_NODES = 512

    def group_nodes(self, level: int, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First node and node count of groups g (N,) at ``level`` (count 0: group absent)."""
        ng = self.node_group[level]
        first = np.searchsorted(ng, g, side="left")
        return first, np.searchsorted(ng, g, side="right") - first

    def _tables(self, lv: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, bool]:
        n = len(lv["start"])
        j = np.arange(self.FAN)
        kids = np.where(j[None] < lv["n_child"][:, None], lv["child"][:, None] + j[None], -1)
        leaf = lv["n_child"] == 0
        k = np.arange(self.LEAF)
        pos = np.minimum(lv["start"][:, None] + k[None], len(self.perm) - 1)
        segs = np.where(leaf[:, None] & (k[None] < lv["size"][:, None]), self.perm[pos], -1)
        table = np.concatenate([kids.reshape(n, self.FAN), segs.reshape(n, self.LEAF)], axis=1)
        return lv["box"], table, bool(leaf.any())

    def _seg(
        self, start: np.ndarray, size: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Segment ids of the runs, their end points (in run order)."""
        idx = self.perm[_expand(start, size)]
        return idx, self.a[idx], self.b[idx]

    def _boxes(self, start: np.ndarray, size: np.ndarray) -> np.ndarray:
        """(n, 6) boxes of runs: axis = mean segment direction (orientation tensor), extents."""
        _, a, b = self._seg(start, size)
        off = np.cumsum(size) - size
        d = b - a
        sxx = _range_sums(d[:, 0] * d[:, 0], off)
        syy = _range_sums(d[:, 1] * d[:, 1], off)
        sxy = _range_sums(d[:, 0] * d[:, 1], off)
        th = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
        c, s = np.repeat(np.cos(th), size), np.repeat(np.sin(th), size)
        au, bu = a[:, 0] * c + a[:, 1] * s, b[:, 0] * c + b[:, 1] * s
        av, bv = a[:, 1] * c - a[:, 0] * s, b[:, 1] * c - b[:, 0] * s
        lo_u = _range_sums(np.minimum(au, bu), off, np.minimum)
        hi_u = _range_sums(np.maximum(au, bu), off, np.maximum)
        lo_v = _range_sums(np.minimum(av, bv), off, np.minimum)
        hi_v = _range_sums(np.maximum(av, bv), off, np.maximum)
        return np.stack([np.cos(th), np.sin(th), lo_u, hi_u, lo_v, hi_v], axis=1)

    def _split(
        self, start: np.ndarray, size: np.ndarray, box: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cut each run into up to FAN children by log2(FAN) successive median splits.

        Returns the children's starts and sizes (grouped by parent) and each parent's count.
        """
        parent = np.arange(len(start))
        for _ in range(int(np.log2(self.FAN))):
            start, size, parent = self._halve(start, size, parent, box)
        n_child = np.bincount(parent, minlength=len(box))
        return start, size, n_child

    def _halve(
        self, start: np.ndarray, size: np.ndarray, parent: np.ndarray, box: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reorder each run of two or more by the better key and cut it at its median.

        Keys, in the parent box's frame: the midpoint along u (cuts across the segments), along
        v (across a bundle), or the orientation (side-by-side segments whose tilts differ make a
        box as thick as ℓ·Δangle). The key minimising the two halves' summed box area wins.
        """
        cut = size > 1
        if not cut.any():
            return start, size, parent
        st, sz = start[cut], size[cut]
        pos = _expand(st, sz)
        idx, a, b = self._seg(st, sz)
        off = np.cumsum(sz) - sz
        c, s = np.repeat(box[parent[cut], 0], sz), np.repeat(box[parent[cut], 1], sz)
        m, d = 0.5 * (a + b), b - a
        mu, mv = m[:, 0] * c + m[:, 1] * s, m[:, 1] * c - m[:, 0] * s
        du, dv = d[:, 0] * c + d[:, 1] * s, d[:, 1] * c - d[:, 0] * s
        ang = np.mod(np.arctan2(dv, du) + 0.5 * np.pi, np.pi)  # orientation, sign-free
        lu = _range_sums(np.abs(du), off) / sz  # mean extent of a segment along u
        lv = _range_sums(np.abs(dv), off) / sz  # ... and along v
        ru = _range_sums(mu, off, np.maximum) - _range_sums(mu, off, np.minimum)
        rv = _range_sums(mv, off, np.maximum) - _range_sums(mv, off, np.minimum)
        cost = np.stack(
            [(ru + 2 * lu) * (rv + lv), (ru + lu) * (rv + 2 * lv), (ru + lu) * (2 * rv + lv)]
        )
        key = np.choose(np.repeat(np.argmin(cost, axis=0), sz), [mu, mv, ang])
        order = np.lexsort((key, np.repeat(np.arange(len(st)), sz)))
        self.perm[pos] = idx[order]
        half = sz // 2
        # Each cut run becomes [st, st + half), [st + half, st + sz); the others stay.
        n_out = np.where(cut, 2, 1)
        out_start = np.repeat(start, n_out)
        out_size = np.repeat(size, n_out)
        out_parent = np.repeat(parent, n_out)
        first = np.cumsum(n_out) - n_out
        lo, hi = first[cut], first[cut] + 1
        out_size[lo] = half
        out_start[hi] = st + half
        out_size[hi] = sz - half
        return out_start, out_size, out_parent


# ----------------------------------------------------------------------------- Fréchet
def _clamp(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.minimum(np.maximum(x, lo), hi)


def frechet_row(prev: np.ndarray | None, d: np.ndarray) -> np.ndarray:
    """One row of the discrete Fréchet DP (paper C.2.2, Eq. 15), vectorised over the batch axis.

    ``ca[i, j] = max(d[i, j], min(ca[i-1, j], ca[i-1, j-1], ca[i, j-1]))``. Within a row the
    recurrence ``x_j = max(d_j, min(a_j, x_{j-1}))`` with ``a_j = min(ca[i-1, j], ca[i-1, j-1])``
    is a composition of clamps ``x -> clamp(x, d_j, max(d_j, a_j))``, and clamps compose into
    clamps; the row is an associative (Hillis-Steele) scan in log2(m) vectorised steps. Only min
    and max are used, so the result is bit-identical to the textbook double loop.

    Shapes::

        prev (B, m) row i-1 or None for i = 0, d (B, m) distances of point i to Q  ->  (B, m)
    """
    if prev is None:
        return np.maximum.accumulate(d, axis=-1)
    a = prev.copy()
    a[..., 1:] = np.minimum(prev[..., 1:], prev[..., :-1])
    lo = d.copy()
    hi = np.maximum(d, a)
    m = d.shape[-1]
    off = 1
    while off < m:
        plo, phi = lo[..., :-off], hi[..., :-off]
        clo, chi = lo[..., off:], hi[..., off:]
        new_lo = _clamp(plo, clo, chi)
        new_hi = _clamp(phi, clo, chi)
        lo[..., off:] = new_lo
        hi[..., off:] = new_hi
        off *= 2
    return hi


def _pairwise_dist(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(B, n, 2) x (B, m, 2) -> (B, n, m) Euclidean distances."""
    return norms(P[:, :, None, :] - Q[:, None, :, :])


def discrete_frechet_matrix(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The full discrete Fréchet DP matrix: ``ca[b, i, j] = d_F(P_b[:i+1], Q_b[:j+1])``.

    Shapes::

        P (B, n, 2) or (n, 2) broadcast over B, Q (B, m, 2)  ->  (B, n, m)
    """
    Q = np.asarray(Q, dtype=np.float64)
    P = np.broadcast_to(np.asarray(P, dtype=np.float64), (Q.shape[0], *np.shape(P)[-2:]))
    D = _pairwise_dist(P, Q)  # (B, n, m)
    out = np.empty_like(D)
    row = None
    for i in range(D.shape[1]):
        row = frechet_row(row, D[:, i])
        out[:, i] = row
    return out


def discrete_frechet(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Discrete Fréchet distance of whole curves, O(B m) memory. P (B, n, 2) | (n, 2), Q (B, m, 2) -> (B,)."""
    Q = np.asarray(Q, dtype=np.float64)
    P = np.broadcast_to(np.asarray(P, dtype=np.float64), (Q.shape[0], *np.shape(P)[-2:]))
    row = None
    for i in range(P.shape[1]):
        row = frechet_row(row, norms(P[:, i, None, :] - Q))
    assert row is not None
    return row[:, -1]


# ----------------------------------------------------------------------------- soft-DTW
def softmin(x: np.ndarray, gamma: float, axis: int = -1) -> np.ndarray:
    """``min^γ(x) = -γ log Σ exp(-x_i / γ)`` (paper Eq. 18), stable; +inf entries are ignored."""
    z = -np.asarray(x, dtype=np.float64) / gamma
    zmax = np.max(z, axis=axis, keepdims=True)
    zmax = np.where(np.isfinite(zmax), zmax, 0.0)
    with np.errstate(divide="ignore"):
        lse = np.log(np.sum(np.exp(z - zmax), axis=axis)) + np.squeeze(zmax, axis)
    return -gamma * lse


def soft_dtw_row(prev: np.ndarray | None, delta: np.ndarray, gamma: float) -> np.ndarray:
    """One row of the soft-DTW DP (Cuturi & Blondel; paper C.2.3, Eq. 18-19), vectorised.

    ``R[i, j] = Δ[i, j] + min^γ(R[i-1, j-1], R[i-1, j], R[i, j-1])``, ``R[-1, -1] = 0``. With
    ``a_j = min^γ(R[i-1, j-1], R[i-1, j])`` the row recurrence ``R_j = Δ_j + min^γ(a_j, R_{j-1})``
    is linear in ``exp(-R/γ)``, so with ``D = cumsum(Δ)``::

        R_j = D_j - γ · logcumsumexp_{l <= j}((D_{l-1} - a_l) / γ)

    computed with ``np.logaddexp.accumulate``: one vectorised pass per row, no loop over j.

    Shapes::

        prev (B, m) row i-1 or None for i = 0, delta (B, m) costs of point i  ->  (B, m)
    """
    D = np.cumsum(delta, axis=-1)
    if prev is None:
        return D
    a = prev.copy()
    with np.errstate(invalid="ignore"):
        a[..., 1:] = -gamma * np.logaddexp(-prev[..., 1:] / gamma, -prev[..., :-1] / gamma)
    Dm1 = np.zeros_like(D)
    Dm1[..., 1:] = D[..., :-1]
    lcse = np.logaddexp.accumulate((Dm1 - a) / gamma, axis=-1)
    return D - gamma * lcse


def soft_dtw_matrix(P: np.ndarray, Q: np.ndarray, gamma: float) -> np.ndarray:
    """Full soft-DTW matrix with squared Euclidean cost. P (n, 2), Q (B, m, 2) -> (B, n, m)."""
    P = np.asarray(P, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.float64)
    out = np.empty((Q.shape[0], P.shape[0], Q.shape[1]))
    row = None
    for i in range(P.shape[0]):
        diff = P[i] - Q  # (B, m, 2)
        row = soft_dtw_row(row, diff[..., 0] ** 2 + diff[..., 1] ** 2, gamma)
        out[:, i] = row
    return out


def soft_dtw(P: np.ndarray, Q: np.ndarray, gamma: float) -> np.ndarray:
    """Soft-DTW value ``R[n-1, m-1]`` of P (n, 2) against each Q (B, m, 2) -> (B,)."""
    return soft_dtw_matrix(P, Q, gamma)[:, -1, -1]


# ----------------------------------------------------------------------------- correlation
def _corr_from_sums(
    n: np.ndarray,
    si: np.ndarray,
    sii: np.ndarray,
    sij: np.ndarray,
    reg: float,
    all_observed: bool = False,
) -> np.ndarray:
    """Pairwise regularised Pearson correlation averaged over x, y (Eq. 8) from masked sums.

    ``n[..., i, j]`` counts the steps where both i and j are valid, ``si[..., i, j, :]`` sums x_i
    over them, ``sii`` sums x_i², ``sij`` sums x_i x_j (population moments)::

        ρ_ij = cov_ij / sqrt((var_i + reg) (var_j + reg))

    ``reg`` (a variance floor) keeps ρ finite and sends it to 0 when either entity is static
    (zero variance), instead of the undefined 0/0; pairs never co-observed get ρ = 0.
    """
    # all_observed (every n >= 1, the caller knows): max(n, 1) is n and the mask keeps all.
    nn = (n if all_observed else np.maximum(n, 1))[..., None]  # (..., C, C, 1)
    mi = si / nn
    vi = sii / nn
    vi -= mi * mi
    np.maximum(vi, 0.0, out=vi)
    # n is symmetric (both-valid counts), so x_j's mean and variance over the steps where i
    # and j are both valid, swap(si) / nn and swap(sii) / nn - mj², are the transposes of
    # x_i's: the same values, not recomputed.
    mj = mi.swapaxes(-2, -3)
    cov = sij / nn
    cov -= mi * mj
    vr = vi + reg
    vr = vr * vr.swapaxes(-2, -3)  # (vi + reg) (vj + reg)
    cov /= np.sqrt(vr, out=vr)
    rho = np.minimum(np.maximum(cov, -1.0, out=cov), 1.0, out=cov)  # clip, (..., C, C, 2)
    if not all_observed:
        rho = np.where((n > 0)[..., None], rho, 0.0)
    return 0.5 * (rho[..., 0] + rho[..., 1])


# Positions are centred on the image centre before forming sums of squares, which keeps the
# moment formula's cancellation error well below the variance floor.
_CENTRE = 0.5


def _step_terms(
    x: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-step masked sum terms. x (..., C, 2) centred, v (..., C) -> n, si, sii, sij."""
    w = (v[..., :, None] & v[..., None, :]).astype(np.float64)  # (..., C, C)
    xi = x[..., :, None, :]  # (..., C, 1, 2)
    xj = x[..., None, :, :]  # (..., 1, C, 2)
    wi = w[..., None]
    return w, wi * xi, wi * (xi * xi), wi * (xi * xj)


def prefix_correlations(positions: np.ndarray, valid: np.ndarray, reg: float) -> np.ndarray:
    """Correlation matrix (Eq. 8) of every prefix ``0..t``, with pairwise validity masking.

    Shapes::

        positions (T, C, 2), valid (T, C)  ->  (T, C, C), symmetric, diagonal meaningless
    """
    x = np.asarray(positions, dtype=np.float64) - _CENTRE
    terms = _step_terms(x, np.asarray(valid, dtype=bool))
    n, si, sii, sij = (np.cumsum(a, axis=0) for a in terms)  # sequential sums, as the stream
    return _corr_from_sums(n, si, sii, sij, reg)


class RunningCorrelation:
    """Incremental :func:`prefix_correlations`: O(C²) per step, same operations in the same order.

    Shapes::

        push: positions (C, 2), valid (C,)  ->  (C, C)
    """

    def __init__(self, n_entities: int, reg: float) -> None:
        C = n_entities
        self.reg = float(reg)
        self.n = np.zeros((C, C))
        self.si = np.zeros((C, C, 2))
        self.sii = np.zeros((C, C, 2))
        self.sij = np.zeros((C, C, 2))
        self.all_observed = False  # every pair co-observed at least once (n >= 1 everywhere)

    def push(self, positions: np.ndarray, valid: np.ndarray) -> np.ndarray:
        x = positions - _CENTRE
        if valid.all():
            # Every pair co-observed: the terms of _step_terms with w = 1, whose products
            # 1.0 * y are y exactly, so the sums get the same bits in fewer NumPy calls.
            xi = x[:, None, :]  # (C, 1, 2), broadcast over j
            self.n += 1.0
            self.si += xi
            self.sii += xi * xi
            self.sij += xi * x[None, :, :]
            self.all_observed = True
        else:
            w, si, sii, sij = _step_terms(x, valid)
            self.n += w
            self.si += si
            self.sii += sii
            self.sij += sij
        return _corr_from_sums(self.n, self.si, self.sii, self.sij, self.reg, self.all_observed)


def _triu(C: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upper-triangle (k = 1) row and column indices and mask of a C x C matrix, cached."""
    got = _TRIU.get(C)
    if got is None:
        iu, ju = np.triu_indices(C, k=1)
        mask = np.zeros((C, C), dtype=bool)
        mask[iu, ju] = True
        got = _TRIU[C] = (iu, ju, mask)
        for arr in got:
            arr.flags.writeable = False
    return got


_TRIU: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def correlation_l1(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``Σ_{i<j} |a_ij - b_ij|`` (paper Eq. 9) over the last two axes. (..., C, C) -> (...)."""
    iu, ju, _ = _triu(a.shape[-1])
    return np.abs(a[..., iu, ju] - b[..., iu, ju]).sum(axis=-1)


def correlation_l1_entities(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Each entity's half share of :func:`correlation_l1`: ``½ Σ_{j≠c} |a_cj - b_cj|`` over the
    upper triangle (pair i<j gives half its term to i and half to j), so the shares sum to
    ``correlation_l1(a, b)``. (..., C, C) -> (..., C)."""
    d = np.triu(np.abs(a - b), k=1)
    return 0.5 * (d.sum(axis=-1) + d.sum(axis=-2))


def correlation_l1_both(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(:func:`correlation_l1`, :func:`correlation_l1_entities`) of one pair, ``|a - b|`` formed
    once; the same elements summed in the same layout, so the same bits. (..., C, C) ->
    (...), (..., C)."""
    iu, ju, mask = _triu(a.shape[-1])
    d = np.abs(a - b)
    l1 = d[..., iu, ju].sum(axis=-1)
    d = np.where(mask, d, 0.0)  # np.triu(d, k=1)
    return l1, 0.5 * (d.sum(axis=-1) + d.sum(axis=-2))
