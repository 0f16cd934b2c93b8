"""FIDeL-style visual baseline: patch features of the RGB video matched by optimal transport.

The paper's vision-only comparison (Table 8, §4.2 "Visual-semantic alignment", [11]): patch-level
feature alignment via optimal transport, scored as the minimum cost over the nominal frames, with
an optional VLM filter of semantically irrelevant anomalies. It reads an episode's frames
(``Episode.video_path()``), never its tracks, so benign visual changes (distractors, a moved
camera, other lighting) reach it exactly as failures do, which is the claim the testbed checks.

Fit (nominal episodes with video)
---------------------------------
1. *Memory*: for every nominal episode e and every frame index t on the fixed grid
   ``t % frame_stride == 0``, ``t < T_e``, the per-patch features of frame t
   (:mod:`watchdog.detectors.features`; hist+HOG on an 8×8 grid at 128² by default), stored as float16.
2. *Normalisation*: the leave-one-out raw cost of every memory frame (its cost against the other
   episodes' memory, as in Score step 1), whose mean μ and std σ turn raw costs into
   ``z = (cost - μ) / σ``: a nominal frame scores about 0, in units of nominal spread. (With a
   single nominal episode there is no leave-one-out: μ = 0, σ = 1.)

Score (what ``score()[t]`` is)
------------------------------
1. For a scored frame t (``t % frame_stride == 0``) with patch features x (P, D) and patch
   centres p (P, 2) in [0, 1]: for each candidate memory frame y (see 2), the cost matrix is
   ``M_ij = sqrt(|x_i - y_j|² + position_weight² |p_i - p_j|²)`` (so a patch can only match
   look-alikes nearby; ``position_weight = 0`` gives a pure bag of patches), and its exact earth
   mover's distance with uniform patch weights is ``ot.emd2(1/P, 1/P, M)`` (POT's network
   simplex). The raw cost is the minimum over candidates.
2. *Progress window*: the candidates of episode e are its memory frames with
   ``|index - target_e(t)| <= window``; ``target_e(t) = t`` for ``align="index"`` and
   ``t · (T_e - 1) / (T_ref - 1)`` (rounded to the grid; ``T_ref`` the median nominal length)
   for ``align="progress"``, both clipped to e's last memory frame, so a test episode that
   runs past the nominal ones is compared with their final frames.
3. *Hold-last*: ``score[t] = z[t - t % frame_stride]``, the latest scored frame at or before t.
   The grid is fixed (t % k == 0, not relative to T), so the score is causal (frames <= t only)
   and prefix-invariant.

The minimum is exact and computed with far fewer EMDs than candidates: the relaxed EMD
``max(mean_i min_j M_ij, mean_j min_i M_ij)`` (every patch's mass travels at least its
cheapest distance; Kusner et al. 2015) is a lower bound of the EMD, ~0.99 of it on these
frames. The cost matrices of all candidates are computed in one batched product, candidates are
visited in increasing bound, and the loop stops once the bound reaches the best EMD found (on
the table-setting videos 5 of ~200 candidates need ``ot.emd2`` for a nominal frame at fit, ~36
for test frames, which include camera shifts).

Heatmap: :meth:`FIDeL.heatmap` gives, for the frame behind ``score[t]``, each patch's transport
cost ``P · Σ_j π_ij M_ij`` (its share of the EMD, in cost units), minimised per patch over all
the candidates; :func:`heatmap_overlay` / :func:`write_heatmap` draw it over the frame.

Online form: the detector ignores positions and validity (so the causal fill rule of
:func:`~watchdog.core.episode.forward_fill` cannot affect it; gap episodes score like their video). ``stream(template)`` returns a
:class:`FidelStream` whose ``update(positions, valid)`` at step t reads frame t from the
*template episode's video* (the recorded camera stream), and whose ``push_frame(rgb)`` takes a
live camera frame instead; both return what ``score`` gives at that step. (A live sim rollout,
whose mp4 does not exist yet, must use ``push_frame``.)

Attribution (issue #22): FIDeL does not offer ``entity_scores`` (``can_attribute()`` is
False, ``entity_scores`` raises :class:`~watchdog.core.errors.NotAvailableError`). Mapping the patch
heatmap to entities is neither cheap nor honest here: (1) the heatmap needs each patch's
transport cost against *every* candidate (the exact per-patch minimum), while the score's
exact minimum prunes to a few EMDs by the relaxed bound, so attribution would cost one EMD per
candidate (~200 per scored frame, ~40× the score); (2) assigning patches to entities needs the
entity masks or tracks, which this detector by design never reads (its point is a vision-only
comparison), so the attribution would come from the tracker rather than from FIDeL. The
heatmap (:meth:`FIDeL.heatmap`) stays available for inspection.

VLM filter: out of scope here (no local VLM). :meth:`FIDeL.set_semantic_filter` is the hook: a
callable ``(frame, heat, z, t) -> z'`` applied to scored frames whose z exceeds a level, e.g. a
VLM from :mod:`watchdog.perception` asked whether the hot patches are task-relevant. It is not a
hyperparameter and is not saved.

Speed (one CPU core, ``scripts/bench_detectors.py --sections fidel --fidel-k 30``, 256² video):
hist/HOG features ~2.4 ms per frame; a scored frame against 30 nominal episodes (~200 window
candidates) ~18 ms thread-CPU at p50 (84 ms p99); with the default stride 5 that is ~8 ms per
step on average (held steps cost nothing); fit (memory + leave-one-out) ~55 s. Cost grows
linearly with the number of nominal episodes. Decoded features and raw costs are cached per
(video path, mtime, size) inside the instance (LRU of :data:`CACHE_SIZE` videos, not persisted,
cleared by ``fit``), so repeated scoring of the same video (prefixes, ``check_detector``,
calibrate then evaluate) is cheap. The memory takes ``P · D · 2`` bytes per stored frame
(12.8 kB at the defaults: ~29 MB for 30 nominal episodes of ~24 s, saved as is in arrays.npz).

Shapes::

    frames (T, H, W, 3) uint8; features per frame (P, D), P = grid²
    fitted: mem_feats_ (M, P, D) float16; mem_index_, mem_episode_ (M,) int64;
            episode_len_ (E,) int64; loo_costs_ (M,) float64; cost_mean_, cost_std_ float
    score (T,); heatmap (grid, grid)
"""

from __future__ import annotations

import collections
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, DatasetError
from watchdog.detectors.base import BaseDetector, StreamScorer
from watchdog.detectors.features import FeatureExtractor, make_extractor, patch_centres
from watchdog.io.video import count_frames, read_frame, read_frames

CACHE_SIZE = 32  # videos whose features / raw costs an instance keeps
_CHUNK = 64  # frames per feature-extraction call
_BLOCK = 256  # candidate frames per batched cost-matrix computation

SemanticFilter = Callable[[np.ndarray, np.ndarray, float, int], float]
"""``(frame (H, W, 3) uint8, heat (gh, gw), z, t) -> z'``: the optional VLM-filter hook."""


def require_video(episode: Episode) -> Path:
    """The episode's video file, or a one-line :class:`DatasetError` naming the episode."""
    p = episode.video_path()
    if p is None:
        name = episode.episode_id or f"{episode.task}/seed={episode.seed}"
        raise DatasetError(
            f"episode {name!r}: fidel needs its RGB video, but meta['video'] "
            f"({episode.meta.get('video')!r}, root {episode.root!r}) is not a file"
        )
    return p


class FIDeL(BaseDetector):
    """Patch features + exact OT (``ot.emd2``) against nominal frames in a progress window.

    Args:
        features: ``"hist-hog"`` (no weights) or ``"dinov2"`` (needs ``model_path``).
        model_path: Local directory of a transformers checkpoint (``features="dinov2"``).
        image_size: Side of the square the frames are resized to; None for the extractor's
            default (128 for hist-hog, 224 for dinov2).
        grid: Patches per side (grid² patches).
        frame_stride: Score every k-th frame (``t % k == 0``), hold the last score in between;
            the memory holds the same frames of the nominal episodes. 5 = 3 Hz at 15 fps.
        window: Half-width of the progress window, in frames (15 = ±1 s at 15 fps).
        align: ``"index"`` (same frame index) or ``"progress"`` (index scaled by
            ``T_e / T_ref``, see the module docstring).
        position_weight: Weight of the patch displacement in the OT ground cost (image units).
        colour_bins: Bins per RGB channel (hist-hog).
        hog_weight: Share of the HOG part in a patch feature (hist-hog).
        device: Torch device (dinov2).
        batch_size: Frames per forward pass (dinov2).
    """

    name: ClassVar[str] = "fidel"

    mem_feats_: np.ndarray
    mem_index_: np.ndarray
    mem_episode_: np.ndarray
    episode_len_: np.ndarray
    loo_costs_: np.ndarray
    cost_mean_: float
    cost_std_: float

    def __init__(
        self,
        features: str = "hist-hog",
        model_path: str | None = None,
        image_size: int | None = None,
        grid: int = 8,
        frame_stride: int = 5,
        window: int = 15,
        align: str = "index",
        position_weight: float = 1.0,
        colour_bins: int = 4,
        hog_weight: float = 0.5,
        device: str = "cpu",
        batch_size: int = 8,
    ) -> None:
        self.features = features
        self.model_path = model_path
        self.image_size = image_size
        self.grid = grid
        self.frame_stride = frame_stride
        self.window = window
        self.align = align
        self.position_weight = position_weight
        self.colour_bins = colour_bins
        self.hog_weight = hog_weight
        self.device = device
        self.batch_size = batch_size
        self._extractor: FeatureExtractor | None = None
        self._feat_cache: collections.OrderedDict[tuple[str, int, int], tuple[np.ndarray, int]]
        self._feat_cache = collections.OrderedDict()
        self._cost_cache: dict[tuple[str, int, int], np.ndarray] = {}
        self._filter: SemanticFilter | None = None
        self._filter_above = 0.0

    # ------------------------------------------------------------------ configuration
    def _check_params(self) -> None:
        if int(self.frame_stride) < 1:
            raise ConfigError(f"fidel: frame_stride must be >= 1, got {self.frame_stride}")
        if int(self.window) < 0:
            raise ConfigError(f"fidel: window must be >= 0 frames, got {self.window}")
        if self.align not in ("index", "progress"):
            raise ConfigError(f"fidel: align must be 'index' or 'progress', got {self.align!r}")
        if not (np.isfinite(self.position_weight) and self.position_weight >= 0):
            raise ConfigError(f"fidel: position_weight must be >= 0, got {self.position_weight}")

    def extractor(self) -> FeatureExtractor:
        """The feature extractor these hyperparameters describe (built once, lazily)."""
        if self._extractor is None:
            if self.features == "hist-hog":
                opts: dict[str, Any] = {
                    "image_size": self.image_size,
                    "grid": self.grid,
                    "colour_bins": self.colour_bins,
                    "hog_weight": self.hog_weight,
                }
            else:
                opts = {
                    "model_path": self.model_path,
                    "image_size": self.image_size,
                    "grid": self.grid,
                    "device": self.device,
                    "batch_size": self.batch_size,
                }
            self._extractor = make_extractor(self.features, **opts)
        return self._extractor

    def set_semantic_filter(self, fn: SemanticFilter | None, above: float = 0.0) -> None:
        """Install the optional VLM-filter hook (None removes it); not saved with the model.

        ``fn(frame, heat, z, t)`` is called for every scored frame t whose z exceeds ``above``,
        with that frame (H, W, 3) uint8, its :meth:`heatmap` (gh, gw) and z; its return value
        replaces z. It must look at frame t only (causality) and be deterministic.
        """
        self._filter, self._filter_above = fn, float(above)

    # ------------------------------------------------------------------ features (cached)
    def _extract(self, frames: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 -> (N, P, D) float16."""
        return np.asarray(self.extractor()(frames), np.float32).astype(np.float16)

    def _video_features(self, episode: Episode) -> tuple[tuple[str, int, int], np.ndarray, int]:
        """(cache key, (J, P, D) float16 features of the grid frames, video frame count)."""
        path = require_video(episode)
        st = path.stat()
        key = (str(path.resolve()), int(st.st_mtime_ns), int(st.st_size))
        hit = self._feat_cache.get(key)
        if hit is not None:
            self._feat_cache.move_to_end(key)
            return key, hit[0], hit[1]
        frames = read_frames(path, step=int(self.frame_stride))  # frames t % stride == 0
        n = count_frames(path)
        parts = [self._extract(frames[s : s + _CHUNK]) for s in range(0, len(frames), _CHUNK)]
        feats = np.concatenate(parts)
        feats.setflags(write=False)
        self._feat_cache[key] = (feats, n)
        while len(self._feat_cache) > CACHE_SIZE:
            old, _ = self._feat_cache.popitem(last=False)
            self._cost_cache.pop(old, None)
        return key, feats, n

    def _episode_features(self, episode: Episode) -> tuple[tuple[str, int, int], np.ndarray]:
        """Cache key and the (J, P, D) grid-frame features of steps 0..T-1 of ``episode``."""
        key, feats, n = self._video_features(episode)
        if n < episode.T:
            raise DatasetError(
                f"episode {episode.episode_id!r}: video {key[0]} has {n} frames, "
                f"the episode has {episode.T} steps"
            )
        return key, feats[: (episode.T - 1) // int(self.frame_stride) + 1]

    # ------------------------------------------------------------------ fit
    def _fit(self, episodes: list[Episode]) -> None:
        self._check_params()
        self._cost_cache.clear()
        feats, index, owner, lengths = [], [], [], []
        for e, ep in enumerate(episodes):
            _, f = self._episode_features(ep)
            feats.append(f)
            index.append(np.arange(len(f), dtype=np.int64) * int(self.frame_stride))
            owner.append(np.full(len(f), e, np.int64))
            lengths.append(ep.T)
        self.mem_feats_ = np.ascontiguousarray(np.concatenate(feats))
        self.mem_index_ = np.concatenate(index)
        self.mem_episode_ = np.concatenate(owner)
        self.episode_len_ = np.asarray(lengths, np.int64)
        self._prepare()
        if len(episodes) >= 2:
            loo = np.array(
                [
                    self._min_cost(
                        self.mem_feats_[m], int(self.mem_index_[m]), int(self.mem_episode_[m])
                    )
                    for m in range(len(self.mem_index_))
                ]
            )
            mu, sd = float(loo.mean()), float(loo.std())
        else:
            loo, mu, sd = np.zeros(len(self.mem_index_)), 0.0, 1.0
        self.loo_costs_ = loo
        self.cost_mean_ = mu
        self.cost_std_ = max(sd, 1e-9 + 1e-6 * abs(mu))

    def _prepare(self) -> None:
        """Derived lookup arrays (not persisted): squared norms, last frame per episode."""
        self._mem_sq = (self.mem_feats_.astype(np.float64) ** 2).sum(-1)  # (M, P)
        E = len(self.episode_len_)
        last = np.zeros(E, np.int64)
        np.maximum.at(last, self.mem_episode_, self.mem_index_)
        self._mem_last = last  # (E,) last memory frame index of each episode
        self._ref_len = float(np.median(self.episode_len_))
        pc = patch_centres(self.extractor().grid)
        self._pos_d2 = (self.position_weight**2) * ((pc[:, None] - pc[None]) ** 2).sum(-1)  # (P, P)
        P = len(pc)
        if self.mem_feats_.shape[1] != P:
            raise DatasetError(
                f"fidel: stored features have {self.mem_feats_.shape[1]} patches, the extractor "
                f"gives {P}"
            )
        self._uniform = np.full(P, 1.0 / P)

    # ------------------------------------------------------------------ OT core
    def _candidates(self, t: int, exclude: int = -1) -> np.ndarray:
        """Memory rows inside the progress window of frame ``t`` (episode ``exclude`` left out)."""
        k = int(self.frame_stride)
        if self.align == "progress" and self._ref_len > 1:
            scale = (self.episode_len_ - 1) / (self._ref_len - 1)
            target = np.rint(t * scale / k).astype(np.int64) * k
        else:
            target = np.full(len(self.episode_len_), t, np.int64)
        target = np.minimum(target, self._mem_last)
        ok = np.abs(self.mem_index_ - target[self.mem_episode_]) <= int(self.window)
        if exclude >= 0:
            ok &= self.mem_episode_ != exclude
        return np.flatnonzero(ok)

    def _cost_matrices(self, q: np.ndarray, cand: np.ndarray) -> np.ndarray:
        """(C, P, P) ground costs ``M[c, i, j]`` between query patch i and patch j of memory
        frame ``cand[c]``; q is (P, D)."""
        x = q.astype(np.float64)
        base = (x**2).sum(1)[:, None] + self._pos_d2  # (P, P): ‖x_i‖² + positional term
        out = np.empty((len(cand), len(x), len(x)))
        for s in range(0, len(cand), _BLOCK):
            c = cand[s : s + _BLOCK]
            d2 = out[s : s + len(c)]
            y = self.mem_feats_[c].astype(np.float64)  # (B, P, D)
            np.matmul(x, y.transpose(0, 2, 1), out=d2)  # (B, P, P): x_i . y_j
            d2 *= -2.0
            d2 += base
            d2 += self._mem_sq[c][:, None, :]
            np.maximum(d2, 0.0, out=d2)
            np.sqrt(d2, out=d2)
        return out

    def _min_cost(self, q: np.ndarray, t: int, exclude: int = -1) -> float:
        """Exact min over the window's memory frames of ``ot.emd2`` to query features q (P, D).

        Candidates are visited in increasing relaxed-EMD bound ``max(mean_i min_j M_ij,
        mean_j min_i M_ij)`` (each patch's mass moves at least its cheapest distance), and the
        loop stops when the bound reaches the best EMD found; the pruned candidates cannot be
        lower, so the minimum is the one over all candidates.
        """
        import ot

        cand = self._candidates(t, exclude)
        if len(cand) == 0:  # only when every other episode is excluded and has no frames
            return 0.0
        M = self._cost_matrices(q, cand)
        bound = np.maximum(M.min(2).mean(1), M.min(1).mean(1))
        best = np.inf
        for i in np.argsort(bound, kind="stable"):
            if bound[i] >= best:
                break
            best = min(
                best, float(ot.emd2(self._uniform, self._uniform, M[i], check_marginals=False))
            )
        return best

    def _patch_costs(self, q: np.ndarray, t: int) -> np.ndarray:
        """(P,) per-patch transport cost, minimised over every window candidate."""
        import ot

        P = len(q)
        out = np.full(P, np.inf)
        for M in self._cost_matrices(q, self._candidates(t)):
            plan = ot.emd(self._uniform, self._uniform, M, check_marginals=False)
            out = np.minimum(out, P * (plan * M).sum(1))
        return out

    # ------------------------------------------------------------------ score
    def _raw_costs(self, key: tuple[str, int, int], feats: np.ndarray) -> np.ndarray:
        """(J,) raw min-EMD of the grid frames in ``feats`` (computed once per video)."""
        k = int(self.frame_stride)
        cache = self._cost_cache.get(key)
        if cache is None or len(cache) < len(feats):
            new = np.full(len(feats), np.nan)
            if cache is not None:
                new[: len(cache)] = cache
            cache = self._cost_cache[key] = new
        for j in np.flatnonzero(np.isnan(cache[: len(feats)])):
            cache[j] = self._min_cost(feats[j], int(j) * k)
        return cache[: len(feats)].copy()

    def _z(self, raw: np.ndarray) -> np.ndarray:
        return (raw - self.cost_mean_) / self.cost_std_

    def _grid_scores(self, episode: Episode) -> np.ndarray:
        """(J,) z-scores of the episode's scored frames (filter applied)."""
        key, feats = self._episode_features(episode)
        z = self._z(self._raw_costs(key, feats))
        if self._filter is not None:
            k = int(self.frame_stride)
            for j in np.flatnonzero(z > self._filter_above):
                t = int(j) * k
                heat = self._patch_costs(feats[j], t).reshape(self.extractor().grid)
                frame = read_frame(require_video(episode), t)
                z[j] = float(self._filter(frame, heat, float(z[j]), t))
        return z

    def _score(self, episode: Episode) -> np.ndarray:
        z = self._grid_scores(episode)
        return z[np.arange(episode.T) // int(self.frame_stride)]

    def grid_steps(self, T: int) -> np.ndarray:
        """The scored steps (``t % frame_stride == 0``) among 0..T-1."""
        return np.arange(0, T, int(self.frame_stride))

    # ------------------------------------------------------------------ heatmap
    def heatmap(self, episode: Episode, t: int) -> np.ndarray:
        """(gh, gw) per-patch transport costs behind ``score[t]`` (frame ``t - t % stride``).

        Each patch's share ``P · Σ_j π_ij M_ij`` of the EMD to a candidate memory frame,
        minimised per patch over the window's candidates; raw cost units (the patch mean of a
        single candidate's map is its EMD).
        """
        self._check_episode(episode)
        if not 0 <= t < episode.T:
            raise ConfigError(f"fidel.heatmap: t={t} is outside [0, {episode.T})")
        _, feats = self._episode_features(episode)
        j = t // int(self.frame_stride)
        return self._patch_costs(feats[j], j * int(self.frame_stride)).reshape(
            self.extractor().grid
        )

    # ------------------------------------------------------------------ online
    def stream(self, template: Episode) -> StreamScorer:
        """Online scorer: ``update`` reads frame t from the template's video; see FidelStream."""
        self._check_episode(template)
        return FidelStream(self, template)

    # ------------------------------------------------------------------ persistence
    def _state(self) -> dict[str, np.ndarray]:
        return {
            "mem_feats": self.mem_feats_,
            "mem_index": self.mem_index_,
            "mem_episode": self.mem_episode_,
            "episode_len": self.episode_len_,
            "loo_costs": self.loo_costs_,
            "cost_stats": np.array([self.cost_mean_, self.cost_std_]),
        }

    def _set_state(self, arrays: dict[str, np.ndarray]) -> None:
        self._check_params()
        self.mem_feats_ = np.ascontiguousarray(arrays["mem_feats"], np.float16)
        self.mem_index_ = arrays["mem_index"].astype(np.int64)
        self.mem_episode_ = arrays["mem_episode"].astype(np.int64)
        self.episode_len_ = arrays["episode_len"].astype(np.int64)
        self.loo_costs_ = arrays["loo_costs"].astype(np.float64)
        self.cost_mean_, self.cost_std_ = (float(v) for v in arrays["cost_stats"])
        self._cost_cache.clear()
        self._prepare()


class FidelStream:
    """Online FIDeL scorer for one episode; equals ``FIDeL.score`` step by step.

    The detector is vision-only, so the ``(positions, valid)`` of :meth:`update` are ignored:
    step t's frame is frame t of the template episode's video (a recorded run replayed, as in
    ``check_detector`` and ``watchdog monitor`` replays). For a live camera call
    :meth:`push_frame` with each RGB frame instead. Either way only frames ``t % frame_stride
    == 0`` are featurised and matched; other steps return the held score at once.
    """

    def __init__(self, detector: FIDeL, template: Episode) -> None:
        self._det = detector
        self._tpl = template
        self._t = 0
        self._last = float("nan")

    def _scored(self, q: np.ndarray, t: int) -> float:
        det = self._det
        z = float(det._z(np.array([det._min_cost(q, t)]))[0])
        return z

    def update(self, positions: np.ndarray, valid: np.ndarray) -> float:
        """Step t = number of earlier calls; returns score[t] (frame t of the template video)."""
        t, k = self._t, int(self._det.frame_stride)
        if t % k == 0:
            key, feats, n = self._det._video_features(self._tpl)
            if t >= n:
                raise DatasetError(
                    f"episode {self._tpl.episode_id!r}: video {key[0]} has {n} frames, "
                    f"the stream asked for frame {t}"
                )
            j = t // k
            raw = self._det._raw_costs(key, feats[: j + 1])[j]
            z = float(self._det._z(np.array([raw]))[0])
            if self._det._filter is not None and z > self._det._filter_above:
                z = float(self._det._grid_scores(self._tpl.prefix(t + 1))[j])
            self._last = z
        self._t += 1
        return self._last

    def push_frame(self, rgb: np.ndarray) -> float:
        """Feed the next live frame (H, W, 3) uint8 RGB; returns the score of this step."""
        t, k = self._t, int(self._det.frame_stride)
        if t % k == 0:
            det = self._det
            q = det._extract(np.asarray(rgb)[None])[0]
            z = self._scored(q, t)
            if det._filter is not None and z > det._filter_above:
                heat = det._patch_costs(q, t).reshape(det.extractor().grid)
                z = float(det._filter(np.asarray(rgb), heat, z, t))
            self._last = z
        self._t += 1
        return self._last


# ---------------------------------------------------------------------------- overlays
def heatmap_overlay(
    frame: np.ndarray, heat: np.ndarray, vmax: float | None = None, alpha: float = 0.5
) -> np.ndarray:
    """Blend a (gh, gw) heatmap over an (H, W, 3) uint8 RGB frame (JET colours, 0..vmax).

    Args:
        frame: (H, W, 3) uint8 RGB.
        heat: (gh, gw) non-negative costs (e.g. :meth:`FIDeL.heatmap`).
        vmax: Cost shown as full red; None for the map's maximum.
        alpha: Heatmap opacity in [0, 1].

    Returns:
        (H, W, 3) uint8 RGB.
    """
    import cv2

    frame = np.asarray(frame, np.uint8)
    H, W = frame.shape[:2]
    top = float(np.max(heat)) if vmax is None else float(vmax)
    norm = np.clip(np.asarray(heat, np.float64) / max(top, 1e-12), 0.0, 1.0)
    img = cv2.resize((norm * 255).astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST)
    colour = cv2.cvtColor(cv2.applyColorMap(img, cv2.COLORMAP_JET), cv2.COLOR_BGR2RGB)
    out = (1 - alpha) * frame.astype(np.float64) + alpha * colour.astype(np.float64)
    return np.asarray(np.clip(out.round(), 0, 255), np.uint8)


def write_heatmap(
    path: str | os.PathLike[str],
    detector: FIDeL,
    episode: Episode,
    t: int,
    vmax: float | None = None,
    alpha: float = 0.5,
) -> Path:
    """Write a PNG of [frame | heatmap overlay] for ``score[t]``; returns the path.

    The frame is the one behind ``score[t]`` (``t - t % frame_stride``).
    """
    import cv2

    heat = detector.heatmap(episode, t)
    frame = read_frame(require_video(episode), t - t % int(detector.frame_stride))
    both = np.concatenate([frame, heatmap_overlay(frame, heat, vmax, alpha)], 1)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(both, cv2.COLOR_RGB2BGR)):
        raise DatasetError(f"{out}: cannot write image")
    return out
