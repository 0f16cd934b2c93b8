"""Timing-aware TPC (``tpc-time``): each entity against the experts *at the same progress* (issue #17).

Not in the paper. TPC's projection (B.3 Eq. 5) is timing-free: a point is scored by its distance
to the nearest expert *polyline*, wherever along it the experts were at that time. An object that
is never picked, or a gripper that skips a step, stays on some expert's path and is invisible to
it. This detector keeps Eq. 5-7's structure -- a per-entity distance to the experts, normalised
leave-one-out (Eq. 6), averaged over time with exponential weights (Eq. 7, causal form as in
:mod:`watchdog.detectors.tpc`) -- but measures the distance to the expert positions at the *aligned step*,
found by a causal open-ended dynamic time warping of the observed prefix to each expert.

Per step t (``score()[t]`` uses steps ``0..t`` only):

0. *Frame*: positions ``x_c(t)`` (image-normalised) in ``frame`` ("image" or "scene", the
   causal :class:`~watchdog.detectors.kernels.SceneFrame` of TPC), experts the same way.
1. *Alignment cost* to step j of expert k: ``c_k(t, j) = mean_{c ∈ V(t) ∩ V_k(j)} |x_c(t) -
   e_kc(j)|`` over the entities valid at t and valid in expert k at j (0 when there is none:
   no evidence moves the alignment); ``+inf`` past the expert's end.
2. *Open-ended DTW*, asymmetric step pattern (one cost term per *observed* step, so every
   ``D_k(t, ·)`` sums t + 1 terms and is comparable across j; the expert advances 0 to
   ``max_step`` steps per observed step, which admits pauses and episodes up to ``max_step``
   times faster than an expert)::

       D_k(-1, j) = 0 if j == 0 else inf
       D_k(t, j)  = c_k(t, j) + min_{s=0..max_step} D_k(t-1, j-s)

   The aligned step is ``j*_k(t) = argmin_j D_k(t, j)`` (open end: the prefix may end anywhere
   in the expert). One row per step: O(K T_max C) time and O(K T_max) memory per step.
3. *Aligned distance* (Eq. 5 at one progress): ``r_c(t) = min_k |x_c(t) - e_kc(j*_k(t))|`` over
   the experts in which c is valid at ``j*_k(t)``.
4. *Normalisation* (Eq. 6): ``d̂_c(t) = |r_c(t) - μ_cb| / (σ_cb + eps)``, μ_cb and σ_cb the mean
   and std of ``r_c`` of every expert step scored leave-one-out (each expert aligned to the
   others) whose progress falls in bin b. The progress of a step is ``j*_k / (T_k - 1)`` of the
   expert k that gives the minimum in 3, binned into ``phase_bins`` equal bins;
   ``phase_bins = 1`` is Eq. 6's single μ_c, σ_c. More bins normalise a carried object by the
   spread of the carrying phase and a resting one by the (much smaller) spread at rest. A bin
   with fewer than 2 leave-one-out samples uses the entity's global μ_c, σ_c.
5. *Time weighting* (Eq. 7, causal): ``S_c(t)`` the normalised exponential average with decay λ
   of ``d̂_c`` over the steps where ``r_c`` is defined (c valid and aligned); c's last value is
   held otherwise, 0 before its first. Unlike TPC there is no static filter: an object that
   should be moving at this progress but sits still is the signal.
6. ``S(t) = Σ_c S_c(t)``; ``entity_scores()[t, c] = S_c(t)`` (the rows sum to the score).

Positions at invalid steps are never read (step 1 and 3 use valid entities only), so
``check_detector``'s scrambles leave every score unchanged. ``score`` runs the stream over the
episode, so ``stream() == score()`` exactly.

Use it alone (Table 2 ablation) or fused with TPC: ``fuse:tpc+tpc-time``.

Shapes::

    experts_ (K, T_max, C, 2) framed expert positions (0 where invalid or past the end);
    expert_valid_ (K, T_max, C); expert_len_ (K,); mu_, sigma_ (C, phase_bins); score (T,)
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError
from watchdog.detectors.base import BaseDetector
from watchdog.detectors.kernels import FRAMES, SceneFrame, end_effector_mask, to_frame
from watchdog.detectors.tpc import _ewma_step

__all__ = ["OpenEndDTW", "TPCTime"]


class OpenEndDTW:
    """Causal open-ended DTW of one observed sequence against K padded experts (module doc, 2).

    Args:
        experts: (K, T_max, C, 2) expert positions.
        valid: (K, T_max, C) their validity (False past each expert's end too).
        lengths: (K,) expert lengths.
        max_step: Largest expert advance per observed step (>= 1).
        exclude: An expert index to leave out (leave-one-out statistics), or None.

    Shapes::

        push: x (C, 2), v (C,) -> aligned steps j* (K,), alive (K,) bool
    """

    def __init__(
        self,
        experts: np.ndarray,
        valid: np.ndarray,
        lengths: np.ndarray,
        max_step: int,
        exclude: int | None = None,
    ) -> None:
        K, T_max = valid.shape[:2]
        self.experts, self.valid = experts, valid
        self.max_step = int(max_step)
        self.past_end = np.arange(T_max)[None, :] >= lengths[:, None]  # (K, T_max)
        self.alive = np.ones(K, dtype=bool)
        if exclude is not None:
            self.alive[exclude] = False
        self.D = np.full((K, T_max), np.inf)
        self.D[:, 0] = 0.0

    def push(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Advance one observed step; return the aligned step of every expert (K,)."""
        ok = self.valid[:, :, v]  # (K, T_max, n_v)
        diff = self.experts[:, :, v, :] - x[v]  # (K, T_max, n_v, 2)
        dist = np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1])
        n = ok.sum(axis=-1)  # (K, T_max)
        cost = np.divide(
            np.where(ok, dist, 0.0).sum(axis=-1), n, out=np.zeros(n.shape), where=n > 0
        )
        cost[self.past_end] = np.inf
        prev = self.D
        best = prev.copy()
        for s in range(1, self.max_step + 1):
            np.minimum(best[:, s:], prev[:, :-s], out=best[:, s:])
        self.D = cost + best
        return np.argmin(self.D, axis=1)


class TPCTime(BaseDetector):
    """Timing-aware TPC: per-entity distance to the DTW-aligned expert positions (module doc).

    Args:
        decay: λ of the normalised exponential time weights, in [0, 1); 0 scores each step alone.
        eps: ε of Eq. 6.
        max_step: Largest expert advance per observed step of the alignment (>= 1).
        frame: ``"image"`` or ``"scene"`` (:class:`~watchdog.detectors.kernels.SceneFrame`).
        phase_bins: Progress bins of the normalisation statistics (1 = Eq. 6's per-entity
            μ, σ; module doc, 4).
    """

    name: ClassVar[str] = "tpc-time"
    supports_entity_scores: ClassVar[bool] = True
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {},
        "scene": {"frame": "scene"},
        "objects": {"frame": "objects"},
    }

    experts_: np.ndarray
    expert_valid_: np.ndarray
    expert_len_: np.ndarray
    mu_: np.ndarray
    sigma_: np.ndarray

    def __init__(
        self,
        decay: float = 0.8,
        eps: float = 1e-6,
        max_step: int = 2,
        frame: str = "image",
        phase_bins: int = 1,
    ) -> None:
        self.decay = decay
        self.eps = eps
        self.max_step = max_step
        self.frame = frame
        self.phase_bins = phase_bins

    def _validate_params(self) -> None:
        if self.frame not in FRAMES:
            raise ConfigError(f"{self.name}: frame must be one of {FRAMES}, got {self.frame!r}")
        if not 0.0 <= self.decay < 1.0:
            raise ConfigError(f"{self.name}: decay must be in [0, 1), got {self.decay}")
        if self.eps <= 0 or int(self.max_step) != self.max_step or self.max_step < 1:
            raise ConfigError(
                f"{self.name}: need eps > 0 and an integer max_step >= 1; got "
                f"{self.eps}, {self.max_step}"
            )
        if int(self.phase_bins) != self.phase_bins or self.phase_bins < 1:
            raise ConfigError(
                f"{self.name}: phase_bins must be an integer >= 1, got {self.phase_bins}"
            )

    # ------------------------------------------------------------------ fit
    def _fit(self, episodes: list[Episode]) -> None:
        self._validate_params()
        if len(episodes) < 2:
            raise ConfigError(
                f"{self.name}: needs at least 2 nominal episodes (leave-one-out statistics), "
                f"got {len(episodes)}"
            )
        K, C = len(episodes), episodes[0].C
        lengths = np.array([ep.T for ep in episodes], dtype=np.int64)
        T_max = int(lengths.max())
        X = np.zeros((K, T_max, C, 2))
        V = np.zeros((K, T_max, C), dtype=bool)
        ee = end_effector_mask(self.entity_names_)
        for k, ep in enumerate(episodes):
            f = to_frame(ep.normalized_positions, ep.valid, self.frame, ee)  # (T_k, C, 2)
            X[k, : ep.T] = np.where(ep.valid[..., None], f, 0.0)
            V[k, : ep.T] = ep.valid
        self.experts_, self.expert_valid_, self.expert_len_ = X, V, lengths
        # Leave-one-out aligned distances of every expert step (Eq. 6's μ, σ).
        r, b = zip(
            *(self._aligned(X[k, : lengths[k]], V[k, : lengths[k]], k) for k in range(K)),
            strict=True,
        )
        R, Bn = np.concatenate(r), np.concatenate(b)  # (Σ T_k, C): r (NaN where undefined), bin
        defined = np.isfinite(R)
        if (defined.sum(axis=0) < 2).any():
            c = int(np.argmin(defined.sum(axis=0)))
            raise ConfigError(
                f"{self.name}: entity {self.entity_names_[c]!r} is valid in fewer than 2 nominal "
                "episodes; its aligned-distance statistics cannot be estimated"
            )
        B = int(self.phase_bins)
        self.mu_, self.sigma_ = np.zeros((C, B)), np.zeros((C, B))
        for c in range(C):
            rc, bc = R[defined[:, c], c], Bn[defined[:, c], c]
            for i in range(B):
                sel = rc[bc == i] if B > 1 else rc
                use = sel if len(sel) >= 2 else rc
                self.mu_[c, i], self.sigma_[c, i] = use.mean(), use.std()

    def _aligned(
        self, F: np.ndarray, V: np.ndarray, exclude: int | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """r_c(t) (T, C) of framed positions F (T, C, 2), NaN where undefined, and its bin."""
        dtw = self._dtw(exclude)
        out = np.full(V.shape, np.nan)
        bins = np.zeros(V.shape, dtype=np.int64)
        for t in range(len(V)):
            out[t], bins[t] = self._distance(dtw, F[t], V[t])
        return out, bins

    def _dtw(self, exclude: int | None = None) -> OpenEndDTW:
        return OpenEndDTW(
            self.experts_, self.expert_valid_, self.expert_len_, int(self.max_step), exclude
        )

    def _distance(
        self, dtw: OpenEndDTW, x: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance the alignment with one framed step; r_c (C,), NaN where undefined, and the
        progress bin (C,) of the expert step that gives it."""
        j = dtw.push(x, v)  # (K,)
        k = np.arange(len(j))
        e = self.experts_[k, j]  # (K, C, 2)
        ok = self.expert_valid_[k, j] & v[None, :] & dtw.alive[:, None]  # (K, C)
        diff = e - x[None]
        d = np.where(ok, np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]), np.inf)
        best = np.argmin(d, axis=0)  # (C,) the expert of the minimum
        r = d[best, np.arange(d.shape[1])]  # (C,)
        prog = j[best] / np.maximum(self.expert_len_[best] - 1, 1)
        b = np.minimum((prog * self.phase_bins).astype(np.int64), int(self.phase_bins) - 1)
        return np.where(np.isfinite(r), r, np.nan), b

    # ------------------------------------------------------------------ state
    def _state(self) -> dict[str, np.ndarray]:
        return {
            "experts": self.experts_,
            "expert_valid": self.expert_valid_,
            "expert_len": self.expert_len_,
            "mu": self.mu_,
            "sigma": self.sigma_,
        }

    def _set_state(self, arrays: dict[str, np.ndarray]) -> None:
        self.experts_ = arrays["experts"]
        self.expert_valid_ = arrays["expert_valid"].astype(bool)
        self.expert_len_ = arrays["expert_len"].astype(np.int64)
        self.mu_, self.sigma_ = arrays["mu"], arrays["sigma"]

    # ------------------------------------------------------------------ scoring
    def _rows(self, episode: Episode) -> np.ndarray:
        stream = self.stream(episode)
        rows = np.zeros((episode.T, episode.C))
        for t in range(episode.T):
            stream.update(episode.positions[t], episode.valid[t])
            assert stream.entity_scores_ is not None
            rows[t] = stream.entity_scores_
        return rows

    def _score(self, episode: Episode) -> np.ndarray:
        return self._rows(episode).sum(axis=1)

    def _entity_scores(self, episode: Episode) -> np.ndarray:
        return self._rows(episode)

    def stream(self, template: Episode) -> _TPCTimeStream:
        """Incremental scorer, O(K T_max C) per step; ``score`` runs it, so they are equal."""
        self._check_episode(template)
        return _TPCTimeStream(self, template)


class _TPCTimeStream:
    """Per-step tpc-time: frame, one DTW row per expert, aligned distance, running averages."""

    def __init__(self, det: TPCTime, template: Episode) -> None:
        self.det = det
        H, W = template.image_size
        self.scale = np.array([W, H], dtype=np.float64)
        self.frame = SceneFrame(det.frame, end_effector_mask(det.entity_names_))
        self.dtw = det._dtw()
        C = template.C
        self.num, self.den = np.zeros(C), np.zeros(C)
        self.entities = np.arange(C)
        self.entity_scores_: np.ndarray | None = None

    def update(self, positions: np.ndarray, valid: np.ndarray) -> float:
        det = self.det
        v = np.asarray(valid, dtype=bool)  # (C,)
        x = self.frame.push(np.asarray(positions, dtype=np.float64) / self.scale, v)  # (C, 2)
        r, b = det._distance(self.dtw, x, v)  # (C,), (C,)
        keep = np.isfinite(r)
        mu, sigma = det.mu_[self.entities, b], det.sigma_[self.entities, b]
        dhat = np.zeros_like(r)
        dhat[keep] = np.abs(r[keep] - mu[keep]) / (sigma[keep] + det.eps)
        row = _ewma_step(self.num, self.den, keep, dhat, det.decay)  # Eq. 7, as TPC's
        self.entity_scores_ = row
        return float(row.sum())
