"""Trajectory-matching baselines of paper C.2: AP-RMS, AP-Fréchet and Soft-DTW, in causal form.

All three treat entities independently (Table 8, "Independent") and sum their per-entity scores.
Positions are ``Episode.normalized_positions``. Each detector's per-step definition, and where it
departs from the paper's whole-trajectory formula, is in its class docstring.

Shared preprocessing for AP-RMS and AP-Fréchet (C.2.1 step 1, made causal):

* the causal static filter of TPC (:class:`~watchdog.detectors.kernels.StaticFilter`, ``static_eps``)
  removes tracker jitter first; without it the arc length of a resting object grows with its
  noise and arc-length resampling spreads jitter over the whole sequence;
* experts: kept points resampled to ``n_resample`` points uniformly in *their own* normalised arc
  length, exactly Eq. 11;
* observed episode: its total arc length ``s_N`` is unknown online, so it is replaced by the
  experts' median arc length ``S̄_c`` for that entity: the observed kept points are resampled
  causally at the fixed spacing ``S̄_c / (n_resample - 1)``
  (:class:`~watchdog.detectors.kernels.ArcLengthResampler`). A resampled point is emitted once the entity
  has travelled that far and never changes, so the resampled sequence of a prefix is a prefix
  of the resampled sequence: scores are exactly prefix invariant. A nominal execution (arc
  length ≈ S̄_c) gets ≈ ``n_resample`` points, matched index by index with each expert.
* invalid steps (forward-filled positions) are skipped: they emit no point.

``frame="scene"`` (not in the paper, off by default) first subtracts the initial scene centroid
(:class:`~watchdog.detectors.kernels.SceneFrame`), as TPC's option of the same name; it lets the
benchmark compare TPC and the baselines in the same frame.

Attribution (issue #22): the score is a sum over entities, so ``entity_scores()[t, c]`` is
entity c's term of that sum (AP-RMS: its running mean over time; AP-Fréchet and Soft-DTW: its
current value); rows sum to the score. An entity holds its last value while unobserved (it
emits no point) and is 0 before its first point. The streams expose the row as
``entity_scores_``.

Shapes::

    positions (T, C, 2) normalised; score (T,); entity_scores (T, C)
    experts_ (C, K, n, 2) resampled experts; has_ (C, K) whether expert k observed entity c
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError
from watchdog.detectors.base import BaseDetector
from watchdog.detectors.kernels import (
    FRAMES,
    ArcLengthResampler,
    SceneFrame,
    StaticFilter,
    arc_length_resample,
    discrete_frechet,
    end_effector_mask,
    frechet_row,
    soft_dtw_row,
    static_filter,
    to_frame,
)

__all__ = ["APRMS", "APFrechet", "SoftDTW"]

_MIN_SPACING = 1e-4  # floor on the resampling spacing, for entities the experts never move


def _sqnorm(d: np.ndarray) -> np.ndarray:
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]


def _stat_queries(n_experts: int, max_queries: int) -> np.ndarray:
    """Deterministic, evenly spaced subset of expert indices used as leave-one-out queries."""
    if max_queries < 1:
        raise ConfigError(f"max_stat_experts must be >= 1, got {max_queries}")
    if n_experts <= max_queries:
        return np.arange(n_experts)
    return np.unique(np.linspace(0, n_experts - 1, max_queries).round().astype(np.int64))


class _FramedDetector(BaseDetector):
    """Presets, the ``frame`` check and the per-entity value loop shared by the three baselines."""

    name: ClassVar[str] = "framed-base"
    supports_entity_scores: ClassVar[bool] = True  # per-entity terms of the sum (module doc)
    frame: str = "image"
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "scene": {"frame": "scene"}}

    def _end_effector(self) -> np.ndarray:
        return end_effector_mask(self.entity_names_)

    def _check_frame(self) -> None:
        if self.frame not in FRAMES:
            raise ConfigError(f"{self.name}: frame must be one of {FRAMES}, got {self.frame!r}")

    def _entity_values(self, episode: Episode) -> np.ndarray:
        """(T, C) per-entity per-step values, running the causal state machine."""
        X, V = episode.normalized_positions, episode.valid
        run = self._runner()
        out = np.zeros(V.shape)
        for t in range(len(X)):
            out[t] = run.update_normalised(X[t], V[t])
        return out

    def _runner(self) -> _Runner:
        raise NotImplementedError


class _PointSequences:
    """Causal frame + static filter + arc-length resampler for the C entities of one episode."""

    def __init__(
        self, spacing: np.ndarray, static_eps: float, frame: str, end_effector: np.ndarray
    ) -> None:
        self.frame = SceneFrame(frame, end_effector)
        self.filter = StaticFilter(len(spacing), static_eps)
        self.resamplers = [ArcLengthResampler(float(s)) for s in spacing]

    def push(self, x: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
        """x (C, 2), v (C,) -> per entity the (m, 2) resampled points emitted at this step."""
        x = self.frame.push(x, v)
        keep = self.filter.push(x, v)
        empty = np.zeros((0, 2))
        return [r.push(x[c]) if keep[c] else empty for c, r in enumerate(self.resamplers)]


class _ArcLengthBaseline(_FramedDetector):
    """Fit-time resampling shared by AP-RMS and AP-Fréchet."""

    name: ClassVar[str] = "arc-length-base"
    n_resample: int
    static_eps: float

    experts_: np.ndarray
    has_: np.ndarray
    spacing_: np.ndarray

    def _fit_experts(self, episodes: list[Episode]) -> None:
        if int(self.n_resample) < 2:
            raise ConfigError(f"{self.name}: n_resample must be >= 2, got {self.n_resample}")
        if self.static_eps < 0:
            raise ConfigError(f"{self.name}: static_eps must be >= 0, got {self.static_eps}")
        self._check_frame()
        n = int(self.n_resample)
        C, K = episodes[0].C, len(episodes)
        experts = np.zeros((C, K, n, 2))
        has = np.zeros((C, K), bool)
        arclen = np.full((C, K), np.nan)
        for k, ep in enumerate(episodes):
            x = to_frame(ep.normalized_positions, ep.valid, self.frame, self._end_effector())
            keep = static_filter(x, ep.valid, self.static_eps)
            for c in range(C):
                pts = x[keep[:, c], c]  # (L, 2)
                if len(pts) == 0:
                    continue
                experts[c, k] = arc_length_resample(pts, n)  # Eq. 11
                has[c, k] = True
                arclen[c, k] = np.sqrt(_sqnorm(np.diff(pts, axis=0))).sum()
        if not has.any(axis=1).all():
            c = int(np.argmin(has.any(axis=1)))
            raise ConfigError(
                f"{self.name}: entity {self.entity_names_[c]!r} is never valid in the nominal episodes"
            )
        median_len = np.array([np.median(arclen[c, has[c]]) for c in range(C)])
        self.experts_, self.has_ = experts, has
        self.spacing_ = np.maximum(median_len / (n - 1), _MIN_SPACING)

    def _state(self) -> dict[str, np.ndarray]:
        return {"experts": self.experts_, "has": self.has_, "spacing": self.spacing_}

    def _set_state(self, arrays: dict[str, np.ndarray]) -> None:
        self.experts_, self.has_ = arrays["experts"], arrays["has"]
        self.spacing_ = arrays["spacing"]


class _Runner:
    """Per-episode online state; ``update_normalised`` returns the per-entity values (C,)."""

    def update_normalised(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class _Stream:
    """StreamScorer wrapper: pixels -> normalised, per-entity values -> the detector's score."""

    def __init__(self, runner: _Runner, template: Episode, reduce: _Reducer) -> None:
        H, W = template.image_size
        self.scale = np.array([W, H], dtype=np.float64)
        self.runner = runner
        self.reduce = reduce
        self.entity_scores_: np.ndarray | None = None

    def update(self, positions: np.ndarray, valid: np.ndarray) -> float:
        x = np.asarray(positions, dtype=np.float64) / self.scale
        vals = self.runner.update_normalised(x, np.asarray(valid, dtype=bool))
        score = self.reduce.push(vals)
        self.entity_scores_ = self.reduce.row  # (C,) the summed per-entity terms
        return score


class _Reducer:
    """Per-step reduction of the per-entity values into the score; ``mean_over_time`` for AP-RMS."""

    def __init__(self, mean_over_time: bool) -> None:
        self.mean_over_time = mean_over_time
        self.acc: np.ndarray | None = None
        self.row: np.ndarray | None = None  # (C,) the terms summed by the last push
        self.t = 0

    def push(self, vals: np.ndarray) -> float:
        self.t += 1
        if not self.mean_over_time:
            self.row = np.array(vals, dtype=np.float64)
            return float(vals.sum())
        self.acc = vals.copy() if self.acc is None else self.acc + vals
        self.row = self.acc / self.t
        return float(self.row.sum())

    def rows(self, vals: np.ndarray) -> np.ndarray:
        """(T, C) per-step values -> (T, C) the terms each step's score sums."""
        out = np.zeros(vals.shape)
        for t, v in enumerate(vals):
            self.push(v)
            assert self.row is not None
            out[t] = self.row
        return out


# ----------------------------------------------------------------------------- AP-RMS
class _RMSRunner(_Runner):
    def __init__(self, det: APRMS) -> None:
        self.E = det.experts_  # (C, K, n, 2)
        self.has = det.has_
        self.seq = _PointSequences(det.spacing_, det.static_eps, det.frame, det._end_effector())
        C, K = self.has.shape
        self.cum = np.zeros((C, K))
        self.count = np.zeros(C, np.int64)
        self.value = np.zeros(C)

    def update_normalised(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        n = self.E.shape[2]
        for c, pts in enumerate(self.seq.push(x, v)):
            if not len(pts):
                continue
            for p in pts:
                ref = self.E[c, :, min(int(self.count[c]), n - 1)]  # (K, 2) expert point, padded
                self.cum[c] += _sqnorm(p - ref)
                self.count[c] += 1
            rms = np.sqrt(self.cum[c] / self.count[c])  # (K,) Eq. 12
            self.value[c] = np.where(self.has[c], rms, np.inf).min()  # Eq. 13
        return self.value.copy()


class APRMS(_ArcLengthBaseline):
    """Arc-Length Prefix RMS (paper C.2.1), causal per-step form.

    Per step t and entity c (resampling: module docstring), with ``p̃_1..p̃_n`` the n = n_c(t)
    resampled points emitted so far and ``ṽ^(k)_i`` expert k's i-th resampled point (its last one
    once i > n_resample)::

        d_RMS^(k)(t) = sqrt(1/n Σ_{i<=n} |p̃_i - ṽ^(k)_i|²)            (Eq. 12)
        d*_c(t)     = min_k d_RMS^(k)(t), 0 before c's first point   (Eq. 13)
        S(t)        = Σ_c 1/(t+1) Σ_{τ<=t} d*_c(τ)                    (Eq. 14 up to step t)

    Departure: Eq. 14 averages over the resampled index of the finished trajectory; online the
    average runs over the time steps seen so far (a running mean, the causal reading of "the
    temporal average of these minimal prefix deviations"). Not normalised, as in the paper.

    Args:
        n_resample: Resampled length of the experts (the paper's fixed T).
        static_eps: Static-filter threshold (image-normalised units); 0 disables it.
        frame: ``"image"`` (the paper) or ``"scene"`` (:class:`~watchdog.detectors.kernels.SceneFrame`).
    """

    name: ClassVar[str] = "ap-rms"

    def __init__(
        self, n_resample: int = 100, static_eps: float = 0.015, frame: str = "image"
    ) -> None:
        self.n_resample = n_resample
        self.static_eps = static_eps
        self.frame = frame

    def _fit(self, episodes: list[Episode]) -> None:
        self._fit_experts(episodes)

    def _runner(self) -> _RMSRunner:
        return _RMSRunner(self)

    def _score(self, episode: Episode) -> np.ndarray:
        vals = self._entity_values(episode)  # (T, C)
        red = _Reducer(mean_over_time=True)
        return np.array([red.push(v) for v in vals])

    def _entity_scores(self, episode: Episode) -> np.ndarray:
        return _Reducer(mean_over_time=True).rows(self._entity_values(episode))

    def stream(self, template: Episode) -> _Stream:
        """Incremental scorer: O(K) per emitted point."""
        self._check_episode(template)
        return _Stream(self._runner(), template, _Reducer(mean_over_time=True))


# ----------------------------------------------------------------------------- AP-Fréchet
class _FrechetRunner(_Runner):
    def __init__(self, det: APFrechet) -> None:
        self.E = det.experts_  # (C, K, n, 2)
        self.has = det.has_
        self.mu, self.sigma, self.eps = det.mu_, det.sigma_, float(det.eps)
        self.seq = _PointSequences(det.spacing_, det.static_eps, det.frame, det._end_effector())
        C = self.has.shape[0]
        self.rows: list[np.ndarray | None] = [None] * C
        self.count = np.zeros(C, np.int64)
        self.value = np.zeros(C)

    def update_normalised(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        n = self.E.shape[2]
        for c, pts in enumerate(self.seq.push(x, v)):
            if not len(pts):
                continue
            for p in pts:
                d = np.sqrt(_sqnorm(p - self.E[c]))  # (K, n)
                self.rows[c] = frechet_row(self.rows[c], d)
                self.count[c] += 1
            row = self.rows[c]
            assert row is not None
            # Square prefix: d_F(P̃_{1:i}, Ṽ_{1:i}) = ca[i, i]; once i > n the expert is
            # exhausted and repeating its last point changes no Fréchet distance: ca[i, n].
            j = min(int(self.count[c]), n) - 1
            dstar = np.where(self.has[c], row[:, j], np.inf).min()  # Eq. 16
            self.value[c] = (dstar - self.mu[c]) / (self.sigma[c] + self.eps)  # Eq. 17
        return self.value.copy()


class APFrechet(_ArcLengthBaseline):
    """Arc-Length Prefix Fréchet (paper C.2.2), causal per-step form.

    Per step t and entity c, with the n = n_c(t) resampled points emitted so far (module
    docstring)::

        d*_c(t) = min_k d_F(p̃_{1:n}, ṽ^(k)_{1:n})        (Eq. 15-16, discrete Fréchet, DP)
        d̂_c(t)  = (d*_c(t) - μ_c) / (σ_c + eps)          (Eq. 17), 0 before c's first point
        S(t)    = Σ_c d̂_c(t)

    The DP of the observed prefix against each full resampled expert grows by one row per
    emitted point, O(K n log n) with the clamp scan of :func:`~watchdog.detectors.kernels.frechet_row`;
    ``ca[i, i]`` of that rectangular DP is the square-prefix distance.

    μ_c, σ_c: mean and std over experts of the full-length Fréchet distance to the nearest *other*
    expert (leave-one-out, reduced by the same min as Eq. 16; the paper says "pairwise Fréchet
    distances among the full-length resampled experts"). At most ``max_stat_experts`` evenly
    spaced experts serve as queries, each against all others, to bound the fit cost.

    Args:
        n_resample: Resampled length of the experts (the paper's fixed T).
        static_eps: Static-filter threshold (image-normalised units); 0 disables it.
        eps: ε of Eq. 17.
        max_stat_experts: Leave-one-out queries used for μ, σ.
        frame: ``"image"`` (the paper) or ``"scene"`` (:class:`~watchdog.detectors.kernels.SceneFrame`).
    """

    name: ClassVar[str] = "ap-frechet"

    mu_: np.ndarray
    sigma_: np.ndarray

    def __init__(
        self,
        n_resample: int = 100,
        static_eps: float = 0.015,
        eps: float = 1e-6,
        max_stat_experts: int = 32,
        frame: str = "image",
    ) -> None:
        self.n_resample = n_resample
        self.static_eps = static_eps
        self.eps = eps
        self.max_stat_experts = max_stat_experts
        self.frame = frame

    def _fit(self, episodes: list[Episode]) -> None:
        if len(episodes) < 2:
            raise ConfigError(
                f"{self.name}: needs at least 2 nominal episodes, got {len(episodes)}"
            )
        self._fit_experts(episodes)
        C = self.has_.shape[0]
        self.mu_, self.sigma_ = np.zeros(C), np.zeros(C)
        for c in range(C):
            ks = np.flatnonzero(self.has_[c])
            if len(ks) < 2:
                raise ConfigError(
                    f"{self.name}: entity {self.entity_names_[c]!r} is valid in fewer than 2 "
                    "nominal episodes"
                )
            qs = ks[_stat_queries(len(ks), int(self.max_stat_experts))]
            qi, kj = np.nonzero(qs[:, None] != ks[None, :])  # all (query, other) pairs
            E = self.experts_[c]
            d = discrete_frechet(E[qs[qi]], E[ks[kj]]).reshape(len(qs), len(ks) - 1)
            nearest = d.min(axis=1)  # (Q,)
            self.mu_[c], self.sigma_[c] = nearest.mean(), nearest.std()

    def _runner(self) -> _FrechetRunner:
        return _FrechetRunner(self)

    def _score(self, episode: Episode) -> np.ndarray:
        vals = self._entity_values(episode)
        red = _Reducer(mean_over_time=False)
        return np.array([red.push(v) for v in vals])

    def _entity_scores(self, episode: Episode) -> np.ndarray:
        return _Reducer(mean_over_time=False).rows(self._entity_values(episode))

    def stream(self, template: Episode) -> _Stream:
        """Incremental scorer: one Fréchet DP row (K, n) per emitted point."""
        self._check_episode(template)
        return _Stream(self._runner(), template, _Reducer(mean_over_time=False))

    def _state(self) -> dict[str, np.ndarray]:
        return super()._state() | {"mu": self.mu_, "sigma": self.sigma_}

    def _set_state(self, arrays: dict[str, np.ndarray]) -> None:
        super()._set_state(arrays)
        self.mu_, self.sigma_ = arrays["mu"], arrays["sigma"]


# ----------------------------------------------------------------------------- Soft-DTW
class _SoftDTWCore:
    """Open-end soft-DTW of a growing sequence against padded experts, one DP row per point.

    Shapes: E (B, M, 2) experts, lengths (B,), usable (B,) bool -> push(p (B', 2) | (2,)) -> (B,)
    """

    def __init__(self, E: np.ndarray, lengths: np.ndarray, usable: np.ndarray, gamma: float):
        self.E, self.gamma = E, gamma
        self.pad = np.arange(E.shape[1])[None, :] >= lengths[:, None]  # (B, M)
        self.usable = usable
        self.row: np.ndarray | None = None

    def push(self, p: np.ndarray) -> np.ndarray:
        diff = p[..., None, :] - self.E  # (B, M, 2)
        delta = np.where(self.pad, 0.0, _sqnorm(diff))
        with np.errstate(invalid="ignore", divide="ignore"):
            row = soft_dtw_row(self.row, delta, self.gamma)
        row[self.pad] = np.inf
        self.row = row
        best = row.min(axis=1)  # open end: best expert prefix
        return np.where(self.usable, best, np.inf)


class _SoftDTWRunner(_Runner):
    def __init__(self, det: SoftDTW) -> None:
        self.det = det
        C = det.experts_.shape[0]
        self.cores = [
            _SoftDTWCore(det.experts_[c], det.lengths_[c], det.lengths_[c] > 0, float(det.gamma))
            for c in range(C)
        ]
        self.frame = SceneFrame(det.frame, det._end_effector())
        self.rows = np.zeros(C, np.int64)
        self.value = np.zeros(C)
        self.t = 0

    def update_normalised(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        det = self.det
        x = self.frame.push(x, v)  # every step: the origin is the first step's, not a sample's
        if self.t % int(det.stride_) == 0:
            last = det.mu_.shape[1] - 1
            for c in np.flatnonzero(v):
                dstar = self.cores[c].push(x[c]).min()  # Eq. 20
                j = min(int(self.rows[c]), last)
                self.rows[c] += 1
                self.value[c] = abs(dstar - det.mu_[c, j]) / (det.sigma_[c, j] + det.eps)
        self.t += 1
        return self.value.copy()


class SoftDTW(_FramedDetector):
    """Soft-DTW baseline (paper C.2.3), causal per-step form.

    Sequences are the raw valid positions of each entity at steps ``t ≡ 0 (mod stride)``, with
    ``stride = ceil(T_ref / max_len)`` (T_ref the median expert length): the causal version of
    the paper's linear downsampling to ``T_max``. No static filter: DTW absorbs pauses, and the
    paper applies none. Per sampled step and entity c, with the i rows
    seen so far ``p_1..p_i``::

        R^(k)[i, j] = soft-DTW(p_{1:i}, v^(k)_{1:j}), squared Euclidean cost, γ   (Eq. 18-19)
        d*_c(t)     = min_k min_j R^(k)[i, j]                                  (Eq. 20, open end)
        d̂_c(t)      = |d*_c(t) - μ_c(i)| / (σ_c(i) + eps)                      (Eq. 21)
        S(t)        = Σ_c d̂_c(t) (held between sampled steps; 0 before c's first row)

    Departures: the paper aligns whole trajectories; a prefix is aligned *open-ended* against
    every expert prefix ``v_{1:j}`` (the best j is taken), since an execution at step t may be
    ahead of or behind each expert. Soft-DTW costs accumulate with length, so μ, σ are functions
    of the row index i: mean and std over experts of the same open-end score of expert q's first
    i rows against the *other* experts (leave-one-out, nearest expert as in Eq. 20; at most
    ``max_stat_experts`` evenly spaced queries; an expert shorter than i keeps its last value).
    Zero-padding is replaced by masking. One DP row per sampled step and entity, O(K M) with the
    log-space closed form of :func:`~watchdog.detectors.kernels.soft_dtw_row`.

    Args:
        gamma: Soft-min temperature γ (Eq. 18), in squared image-normalised units.
        max_len: Downsampling target T_max.
        eps: ε of Eq. 21.
        max_stat_experts: Leave-one-out queries used for μ(i), σ(i).
        frame: ``"image"`` (the paper) or ``"scene"`` (:class:`~watchdog.detectors.kernels.SceneFrame`).
    """

    name: ClassVar[str] = "soft-dtw"

    experts_: np.ndarray
    lengths_: np.ndarray
    mu_: np.ndarray
    sigma_: np.ndarray
    stride_: int

    def __init__(
        self,
        gamma: float = 1e-3,
        max_len: int = 128,
        eps: float = 1e-6,
        max_stat_experts: int = 16,
        frame: str = "image",
    ) -> None:
        self.gamma = gamma
        self.max_len = max_len
        self.eps = eps
        self.max_stat_experts = max_stat_experts
        self.frame = frame

    def _fit(self, episodes: list[Episode]) -> None:
        if not self.gamma > 0 or int(self.max_len) < 1:
            raise ConfigError(f"{self.name}: need gamma > 0 and max_len >= 1")
        self._check_frame()
        if len(episodes) < 2:
            raise ConfigError(
                f"{self.name}: needs at least 2 nominal episodes, got {len(episodes)}"
            )
        T_ref = float(np.median([ep.T for ep in episodes]))
        self.stride_ = max(1, math.ceil(T_ref / int(self.max_len)))
        C, K = episodes[0].C, len(episodes)
        seqs = [[np.zeros((0, 2))] * K for _ in range(C)]
        for k, ep in enumerate(episodes):
            x = to_frame(ep.normalized_positions, ep.valid, self.frame, self._end_effector())[
                :: self.stride_
            ]
            v = ep.valid[:: self.stride_]
            for c in range(C):
                seqs[c][k] = x[v[:, c], c]
        M = max(1, max(len(s) for sc in seqs for s in sc))
        self.lengths_ = np.array([[len(s) for s in sc] for sc in seqs])  # (C, K)
        self.experts_ = np.zeros((C, K, M, 2))
        for c in range(C):
            for k in range(K):
                s = seqs[c][k]
                self.experts_[c, k, : len(s)] = s
        self.mu_, self.sigma_ = np.zeros((C, M)), np.zeros((C, M))
        for c in range(C):
            self._fit_stats(c)

    def _fit_stats(self, c: int) -> None:
        """Leave-one-out open-end scores of query experts, row by row, vectorised over pairs."""
        lengths = self.lengths_[c]
        ks = np.flatnonzero(lengths > 0)
        if len(ks) < 2:
            raise ConfigError(
                f"{self.name}: entity {self.entity_names_[c]!r} is valid in fewer than 2 nominal "
                "episodes"
            )
        qs = ks[_stat_queries(len(ks), int(self.max_stat_experts))]
        E = self.experts_[c]  # (K, M, 2)
        Q, K, M = len(qs), E.shape[0], E.shape[1]
        usable = (lengths[None, :] > 0) & (qs[:, None] != np.arange(K)[None, :])  # (Q, K)
        core = _SoftDTWCore(
            np.broadcast_to(E, (Q, K, M, 2)).reshape(Q * K, M, 2),
            np.tile(lengths, Q),
            usable.reshape(-1),
            float(self.gamma),
        )
        scores = np.zeros((Q, M))
        for i in range(int(lengths[qs].max())):
            p = E[qs, min(i, M - 1)]  # (Q, 2); queries past their end are frozen below
            vals = core.push(np.repeat(p, K, axis=0)).reshape(Q, K).min(axis=1)
            alive = i < lengths[qs]
            scores[:, i] = np.where(alive, vals, scores[:, max(i - 1, 0)])
        for i in range(int(lengths[qs].max()), M):
            scores[:, i] = scores[:, i - 1]
        self.mu_[c], self.sigma_[c] = scores.mean(axis=0), scores.std(axis=0)

    def _runner(self) -> _SoftDTWRunner:
        return _SoftDTWRunner(self)

    def _score(self, episode: Episode) -> np.ndarray:
        X, V = episode.normalized_positions, episode.valid
        run = self._runner()
        return np.array([run.update_normalised(X[t], V[t]).sum() for t in range(len(X))])

    def _entity_scores(self, episode: Episode) -> np.ndarray:
        return self._entity_values(episode)

    def stream(self, template: Episode) -> _Stream:
        """Incremental scorer: one soft-DTW DP row (K, M) per sampled step and valid entity."""
        self._check_episode(template)
        return _Stream(self._runner(), template, _Reducer(mean_over_time=False))

    def _state(self) -> dict[str, np.ndarray]:
        return {
            "experts": self.experts_,
            "lengths": self.lengths_,
            "mu": self.mu_,
            "sigma": self.sigma_,
            "stride": np.array(self.stride_),
        }

    def _set_state(self, arrays: dict[str, np.ndarray]) -> None:
        self.experts_, self.lengths_ = arrays["experts"], arrays["lengths"]
        self.mu_, self.sigma_ = arrays["mu"], arrays["sigma"]
        self.stride_ = int(arrays["stride"])
