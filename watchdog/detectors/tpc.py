"""Trajectory Projection and Correlation (TPC), paper §3.3 and Appendix B.3, in causal per-step form.

Three detectors share this module, for the paper's Table 2 ablation:

* ``tpc``       :class:`TPC`, projection + correlation (Eq. 10),
* ``tpc-proj``  :class:`TPCProjection`, the orthogonal-projection score alone (Eq. 5-7),
* ``tpc-corr``  :class:`TPCCorrelation`, the relational correlation penalty alone (Eq. 8-9).

The timing-aware variant ``tpc-time`` (not in the paper; :mod:`watchdog.detectors.tpc_time`) is the fourth
row of that ablation: the same per-entity, leave-one-out-normalised distance, to the experts at
the aligned progress instead of to their timing-free polylines.

Online form (what ``score()[t]`` is)
------------------------------------
The paper scores a whole trajectory; the monitor needs ``S_t`` from steps ``0..t`` only (B.4.3).
Positions are ``Episode.normalized_positions`` (image units, scale-free thresholds). For every
entity c and step t:

0. *Frame* (projection part only): ``frame="image"`` keeps the paper's absolute image
   coordinates; ``frame="scene"`` subtracts the centroid of the entities valid at the episode's
   first step (:class:`~watchdog.detectors.kernels.SceneFrame`), for experts and observed alike;
   ``frame="objects"`` takes that origin over the objects only and leaves the end effector in
   image coordinates (issue #17: the ``scene`` frame's false alarms on camera shift).
1. *Static filter* (B.3 "filtered to remove static segments"), causal: step t is kept for c iff
   c is valid and it is c's first valid step or c moved at least ``static_eps`` away from its
   last kept position (:class:`~watchdog.detectors.kernels.StaticFilter`). Experts are filtered the same
   way; their kept points form the expert polylines of entity c.
2. *Projection* (Eq. 5): for a kept step, ``d*_c(t) = min_k d(p_c(t), V_c^(k))`` the orthogonal
   point-to-polyline distance to the nearest expert polyline of the same entity.
3. *Normalisation* (Eq. 6): ``d̂_c(t) = |d*_c(t) - μ_c| / (σ_c + eps)`` with μ_c, σ_c the mean
   and std of the leave-one-out distances inside the expert set: every kept expert point's
   distance to the nearest *other* expert polyline of the same entity.
4. *Time weighting* (Eq. 7): ``S_c(t) = Σ_{τ ∈ K_c(t)} λ^{n(t)-n(τ)} d̂_c(τ) / Σ_{τ ∈ K_c(t)}
   λ^{n(t)-n(τ)}`` over c's kept steps ``K_c(t)`` up to t, with n(·) the kept-step counter and
   ``λ = decay``; 0 before c's first kept step. ``S_proj(t) = Σ_c S_c(t)``.
5. *Correlation* (Eq. 8-9): ``C^inf(t)`` is the pairwise Pearson matrix (mean over x and y) of the
   prefix ``0..t``, each pair over the steps where both entities are valid, with variance floor
   ``corr_reg``; ``C^exp(t)`` is the element-wise median over experts k of their prefix matrices
   at the same progress, ``C^(k)(τ_k(t))``, ``τ_k(t) = clip(round((t+1) T_k / T_ref) - 1, 0,
   T_k - 1)`` with ``T_ref`` the median expert length. ``S_corr(t) = Σ_{i<j} |C^inf_ij(t) -
   C^exp_ij(t)|``.
6. ``S(t) = S_proj(t) + corr_weight · S_corr(t)`` (Eq. 10; ``corr_weight = 1`` is the paper's sum).

Attribution (issue #22; not in the paper): ``entity_scores()[t, c] = S_c(t) + corr_weight · ½
Σ_{j≠c} |C^inf_cj(t) − C^exp_cj(t)|``, the entity's own projection term plus half of each
correlation pair it belongs to (a pair's deviation cannot be pinned on either of its two
entities, so it is split evenly). The rows sum to ``S(t)`` exactly. An entity unobserved at t
keeps its last ``S_c`` (as the score does) and is left out of the correlation pairs at t's
prefix sums as above; it is 0 before its first kept step, so a never-seen entity's placeholder
ranks with no evidence. The stream exposes the same row as ``entity_scores_``.

Where this departs from the paper, and why
------------------------------------------
* Eq. 7 weights with an unknown final T. Here the weights are anchored at the current step and
  normalised to sum to one, ``w_τ ∝ λ^{n(t)-n(τ)}`` ("derived from an exponential decay"): at
  t = T this *is* Eq. 7 with weights that grow towards the end, and it needs no future. The
  normalisation keeps nominal scores stationary in t (a plain running sum would grow with t and
  rank late nominal steps above early failures). The decay runs over kept steps, so an entity at
  rest keeps its last score instead of forgetting it: a misplaced object that stops moving
  stays flagged.
* μ, σ: "pairwise projection distances within the expert set" are taken leave-one-out and reduced
  by the same min-over-experts as Eq. 5, so that the normalised distance of a nominal point is
  centred. With the mean over *all* expert pairs (a larger number), the ``|·|`` of Eq. 6 would
  give an on-track nominal point (d* ≈ 0) the same score as a point twice as far as typical.
* Correlations are computed over raw time steps, not after resampling to a uniform length T: an
  online prefix has no final length to resample to, and time-resampling changes Pearson
  coefficients only through interpolation. Each prefix is compared with the experts' matrices at
  the same progress, not their full-episode matrices, since early prefixes have not seen the
  later motions yet. The variance floor ``corr_reg`` defines ρ → 0 for a static entity (zero
  variance), which keeps every score finite.
* Invalid steps (``valid == False``: the causal fill of :func:`~watchdog.core.episode.forward_fill`,
  the last valid position held or a zero placeholder before the first) are never kept (no
  projection term, no decay), are left out of the pairwise correlation sums and do not set the
  scene origin, so no score reads a position at an invalid step (``check_detector`` scrambles
  them). The paper (B.1) fills gaps by interpolation and uses them as observed; that needs the
  frame of the reappearance, which an online score at t does not have.
* ``frame="scene"`` is not in the paper. Absolute projections cannot tell a misplaced object
  from a benign shift of the whole workspace (Fig. 3: "absolute kinematics cannot detect this
  relational error"); the paper leaves relations to the correlation term, which is translation
  *and scale* invariant and so barely sees an object set down a few cm off along its normal
  direction of motion. Measuring the projection relative to the initial scene makes the
  geometric term relational too (in the spirit of the relative edge encoding of §3.1). The
  default stays ``"image"``; preset ``"scene"`` selects it.

Shapes::

    positions (T, C, 2) normalised; score (T,)
    fitted: seg_a_, seg_b_ (S, 2) expert segments; seg_group_ (S,) entity; mu_, sigma_ (C,);
            corr_ref_ (T_ref, C, C)
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError
from watchdog.detectors.base import BaseDetector
from watchdog.detectors.kernels import (
    FRAMES,
    PolylineIndex,
    RunningCorrelation,
    SceneFrame,
    StaticFilter,
    correlation_l1,
    correlation_l1_both,
    correlation_l1_entities,
    end_effector_mask,
    prefix_correlations,
    static_filter,
    static_filter_many,
    to_frame,
)

__all__ = ["TPC", "TPCCorrelation", "TPCProjection"]


def _ewma_step(
    num: np.ndarray, den: np.ndarray, keep: np.ndarray, x: np.ndarray, decay: float
) -> np.ndarray:
    """Advance the per-entity normalised exponential average on kept entities; return S_c (C,).

    Computed on all C and copied where kept (the same operations per kept entity as a gather,
    so the same bits; fewer NumPy calls per stream step); ``x`` at entities not kept is unused.
    """
    np.copyto(num, decay * num + x, where=keep)
    np.copyto(den, decay * den + 1.0, where=keep)
    return np.divide(num, den, out=np.zeros(num.shape), where=den > 0)


def _progress_index(t: np.ndarray, T_k: int, T_ref: int) -> np.ndarray:
    """τ_k(t): the step of a length-T_k expert at the progress of step t of a T_ref-step episode."""
    return np.clip(np.round((t + 1) * T_k / T_ref).astype(np.int64) - 1, 0, T_k - 1)


class _TPCBase(BaseDetector):
    """Shared implementation; the three public classes fix which parts are used."""

    name: ClassVar[str] = "tpc-base"
    use_projection: ClassVar[bool] = True
    use_correlation: ClassVar[bool] = True

    # Hyperparameters a variant does not expose keep these values (never used, then).
    static_eps: float = 0.015
    decay: float = 0.8
    eps: float = 1e-6
    corr_reg: float = 1e-3
    corr_weight: float = 1.0
    frame: str = "image"

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {},
        "scene": {"frame": "scene"},
        "objects": {"frame": "objects"},
    }

    seg_a_: np.ndarray
    seg_b_: np.ndarray
    seg_group_: np.ndarray
    mu_: np.ndarray
    sigma_: np.ndarray
    corr_ref_: np.ndarray

    def _end_effector(self) -> np.ndarray:
        """(C,) end-effector mask of the fitted entities (the ``"objects"`` frame)."""
        return end_effector_mask(self.entity_names_)

    def _validate_params(self) -> None:
        if self.frame not in FRAMES:
            raise ConfigError(f"{self.name}: frame must be one of {FRAMES}, got {self.frame!r}")
        if not 0.0 <= self.decay < 1.0:
            raise ConfigError(f"{self.name}: decay must be in [0, 1), got {self.decay}")
        if self.static_eps < 0 or self.eps <= 0 or self.corr_reg <= 0:
            raise ConfigError(
                f"{self.name}: need static_eps >= 0, eps > 0, corr_reg > 0; got "
                f"{self.static_eps}, {self.eps}, {self.corr_reg}"
            )

    # ------------------------------------------------------------------ fit
    def _fit(self, episodes: list[Episode]) -> None:
        self._validate_params()
        if len(episodes) < 2:
            raise ConfigError(
                f"{self.name}: needs at least 2 nominal episodes (leave-one-out statistics), "
                f"got {len(episodes)}"
            )
        self._index: PolylineIndex | None = None
        X = [ep.normalized_positions for ep in episodes]  # K x (T_k, C, 2)
        V = [ep.valid for ep in episodes]  # K x (T_k, C)
        if self.use_projection:
            self._fit_projection(
                [
                    to_frame(x, v, self.frame, self._end_effector())
                    for x, v in zip(X, V, strict=True)
                ],
                V,
            )
        if self.use_correlation:
            self._fit_correlation(X, V)

    def _fit_projection(self, X: list[np.ndarray], V: list[np.ndarray]) -> None:
        C = X[0].shape[1]
        polylines, groups, owners = [], [], []
        q_pts, q_grp, q_own = [], [], []
        keeps = static_filter_many(X, V, self.static_eps)  # (T_k, C) each, in one pass
        for k, (x, keep) in enumerate(zip(X, keeps, strict=True)):
            for c in range(C):
                pts = x[keep[:, c], c]  # (L, 2) kept points = the expert polyline
                if len(pts) == 0:
                    continue
                polylines.append(pts)
                groups.append(c)
                owners.append(k)
                q_pts.append(pts)
                q_grp.append(np.full(len(pts), c))
                q_own.append(np.full(len(pts), k))
        n_experts = np.bincount(np.asarray(groups, np.int64), minlength=C)
        if (n_experts < 2).any():
            c = int(np.argmin(n_experts))
            raise ConfigError(
                f"{self.name}: entity {self.entity_names_[c]!r} is valid in fewer than 2 nominal "
                "episodes; its projection statistics cannot be estimated"
            )
        index = PolylineIndex.from_polylines(polylines, groups, owners)
        # Leave-one-out nearest-expert distances inside the expert set (Eq. 6's μ, σ): one
        # batch of every expert point, its own expert excluded. Inside the bundle of K experts
        # the index finishes them in its box tree (work per point ~K^0.4 on the benchmark
        # task, not the ~K of a ball of radius U + h_max; docs/performance.md).
        grp = np.concatenate(q_grp)
        d = index.query(np.concatenate(q_pts), grp, exclude=np.concatenate(q_own))  # (M,)
        self.mu_ = np.array([d[grp == c].mean() for c in range(C)])
        self.sigma_ = np.array([d[grp == c].std() for c in range(C)])
        self.seg_a_, self.seg_b_, self.seg_group_ = index.a, index.b, index.group
        self._index = index

    def _fit_correlation(self, X: list[np.ndarray], V: list[np.ndarray]) -> None:
        lengths = np.array([len(x) for x in X])
        T_ref = max(1, int(np.round(np.median(lengths))))
        t = np.arange(T_ref)
        refs = []
        for x, v in zip(X, V, strict=True):
            ck = prefix_correlations(x, v, self.corr_reg)  # (T_k, C, C)
            refs.append(ck[_progress_index(t, len(x), T_ref)])
        self.corr_ref_ = np.median(np.stack(refs), axis=0)  # (T_ref, C, C)

    # ------------------------------------------------------------------ state
    def _state(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        if self.use_projection:
            out |= {
                "seg_a": self.seg_a_,
                "seg_b": self.seg_b_,
                "seg_group": self.seg_group_,
                "mu": self.mu_,
                "sigma": self.sigma_,
            }
        if self.use_correlation:
            out["corr_ref"] = self.corr_ref_
        return out

    def _set_state(self, arrays: dict[str, np.ndarray]) -> None:
        self._index = None
        if self.use_projection:
            self.seg_a_, self.seg_b_ = arrays["seg_a"], arrays["seg_b"]
            self.seg_group_ = arrays["seg_group"]
            self.mu_, self.sigma_ = arrays["mu"], arrays["sigma"]
        if self.use_correlation:
            self.corr_ref_ = arrays["corr_ref"]

    def _polyline_index(self) -> PolylineIndex:
        if getattr(self, "_index", None) is None:
            self._index = PolylineIndex(self.seg_a_, self.seg_b_, self.seg_group_)
        assert self._index is not None
        return self._index

    # ------------------------------------------------------------------ scoring
    def _normalised_projection(self, points: np.ndarray, group: np.ndarray) -> np.ndarray:
        """d̂ (Eq. 5-6) of points (N, 2) of entities ``group`` (N,) -> (N,)."""
        d = self._polyline_index().query(points, group)
        return np.abs(d - self.mu_[group]) / (self.sigma_[group] + self.eps)

    supports_entity_scores: ClassVar[bool] = True

    def _terms(self, episode: Episode) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """S_c(t) (T, C) (zeros without projection) and the prefix and expert correlation
        matrices (T, C, C) (None without correlation)."""
        X = episode.normalized_positions  # (T, C, 2)
        V = episode.valid  # (T, C)
        T, C = V.shape
        proj = np.zeros((T, C))
        if self.use_projection:
            F = to_frame(X, V, self.frame, self._end_effector())  # (T, C, 2)
            keep = static_filter(F, V, self.static_eps)  # (T, C)
            tt, cc = np.nonzero(keep)
            dhat = np.zeros((T, C))
            dhat[tt, cc] = self._normalised_projection(F[tt, cc], cc)
            num, den = np.zeros(C), np.zeros(C)
            for t in range(T):
                proj[t] = _ewma_step(num, den, keep[t], dhat[t], self.decay)
        if not self.use_correlation:
            return proj, None, None
        corr = prefix_correlations(X, V, self.corr_reg)  # (T, C, C)
        ref = self.corr_ref_[np.minimum(np.arange(T), len(self.corr_ref_) - 1)]
        return proj, corr, ref

    def _score(self, episode: Episode) -> np.ndarray:
        proj, corr, ref = self._terms(episode)
        total = proj.sum(axis=1)
        if corr is not None and ref is not None:
            total = total + self.corr_weight * correlation_l1(corr, ref)
        return total

    def _entity_scores(self, episode: Episode) -> np.ndarray:
        """(T, C): S_c(t) plus the entity's half share of every correlation pair (module doc)."""
        proj, corr, ref = self._terms(episode)
        if corr is None or ref is None:
            return proj
        return proj + self.corr_weight * correlation_l1_entities(corr, ref)

    def stream(self, template: Episode) -> _TPCStream:
        """Incremental scorer: O(C log S + C²) per step, equal to ``score`` on every prefix."""
        self._check_episode(template)
        return _TPCStream(self, template)


class _TPCStream:
    """Per-step TPC: static filter, one nearest-expert query for the kept entities
    (:meth:`~watchdog.detectors.kernels.PolylineIndex.query_few`, mostly one grid cell each),
    running sums."""

    def __init__(self, det: _TPCBase, template: Episode) -> None:
        self.det = det
        C = template.C
        H, W = template.image_size
        self.scale = np.array([W, H], dtype=np.float64)
        self.t = 0
        self.entity_scores_: np.ndarray | None = None
        self.entities = np.arange(C)
        # Per-stream constants, so that a step allocates only what it computes.
        if det.use_projection:
            self.frame = SceneFrame(det.frame, det._end_effector())
            self.filter = StaticFilter(C, det.static_eps)
            self.num, self.den = np.zeros(C), np.zeros(C)
            self.dhat = np.zeros(C)
            self.index = det._polyline_index()
            self.index.prepare_few()  # its cell grid, built once per index
            self.mu = det.mu_
            self.sig = det.sigma_ + det.eps  # (C,) the same sums as sigma_[group] + eps
        if det.use_correlation:
            self.corr = RunningCorrelation(C, det.corr_reg)
            self.ref = det.corr_ref_
            self.t_last = len(det.corr_ref_) - 1

    def update(self, positions: np.ndarray, valid: np.ndarray) -> float:
        det = self.det
        x = np.asarray(positions, dtype=np.float64) / self.scale  # (C, 2)
        v = np.asarray(valid, dtype=bool)  # (C,)
        total = 0.0
        row = np.zeros(len(v))  # (C,) the step's attribution, as entity_scores()[t]
        if det.use_projection:
            f = self.frame.push(x, v)
            keep = self.filter.push(f, v)
            if keep.any():
                # _normalised_projection for the kept entities (same operations).
                g = self.entities[keep]
                d = self.index.query_few(f[keep], g)
                d -= self.mu[g]
                np.abs(d, out=d)
                d /= self.sig[g]
                self.dhat[keep] = d
            row = _ewma_step(self.num, self.den, keep, self.dhat, det.decay)
            total = float(row.sum())
        if det.use_correlation:
            c = self.corr.push(x, v)
            l1, shares = correlation_l1_both(c, self.ref[min(self.t, self.t_last)])
            total = total + det.corr_weight * float(l1)
            row = row + det.corr_weight * shares
        self.t += 1
        self.entity_scores_ = row
        return total


class TPC(_TPCBase):
    """TPC, projection + correlation (paper B.3, Eq. 10), causal per-step form (module docstring).

    Args:
        static_eps: Static-filter threshold, in image-normalised units (0.015 ≈ 2 px at 128 px).
        decay: λ of the normalised exponential time weights over kept steps, in [0, 1); 0 scores
            each kept step alone.
        eps: ε of Eq. 6.
        corr_reg: Variance floor of the regularised Pearson coefficient, in normalised units²;
            the default ≈ (2 static_eps)²: motions below a few % of the image (tracker jitter of
            resting entities) are not correlated.
        corr_weight: Weight of S_corr in the sum (1 = the paper's S_proj + S_corr).
        frame: ``"image"`` (the paper's absolute coordinates) or ``"scene"`` (projections
            relative to the initial scene centroid, see :class:`~watchdog.detectors.kernels.SceneFrame`).
    """

    name: ClassVar[str] = "tpc"
    use_projection: ClassVar[bool] = True
    use_correlation: ClassVar[bool] = True

    def __init__(
        self,
        static_eps: float = 0.015,
        decay: float = 0.8,
        eps: float = 1e-6,
        corr_reg: float = 1e-3,
        corr_weight: float = 1.0,
        frame: str = "image",
    ) -> None:
        self.static_eps = static_eps
        self.decay = decay
        self.eps = eps
        self.corr_reg = corr_reg
        self.corr_weight = corr_weight
        self.frame = frame


class TPCProjection(_TPCBase):
    """TPC's orthogonal-projection score alone, ``S_proj`` (B.3 Eq. 5-7; Table 2 ablation).

    Args: as :class:`TPC` (``static_eps``, ``decay``, ``eps``, ``frame``).
    """

    name: ClassVar[str] = "tpc-proj"
    use_projection: ClassVar[bool] = True
    use_correlation: ClassVar[bool] = False

    def __init__(
        self,
        static_eps: float = 0.015,
        decay: float = 0.8,
        eps: float = 1e-6,
        frame: str = "image",
    ) -> None:
        self.static_eps = static_eps
        self.decay = decay
        self.eps = eps
        self.frame = frame


class TPCCorrelation(_TPCBase):
    """TPC's relational correlation penalty alone, ``S_corr`` (B.3 Eq. 8-9; Table 2 ablation).

    Pearson coefficients are translation invariant, so there is no ``frame`` to choose.

    Args: ``corr_reg`` as :class:`TPC`.
    """

    name: ClassVar[str] = "tpc-corr"
    use_projection: ClassVar[bool] = False
    use_correlation: ClassVar[bool] = True

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}}

    def __init__(self, corr_reg: float = 1e-3) -> None:
        self.corr_reg = corr_reg
