"""GnnT: predictive spatio-temporal graph transformer (paper §3.2, B.2, Table 6) and ablations.

Detectors (each registered under its ``name``; one code path, the ablations are config
switches set by the class-level ``variant``, paper A.1-A.4):

========================  ==========================================================  =========
name                      variant                                                     paper
========================  ==========================================================  =========
``gnnt``                  2 × GATv2(edge_dim=5) + 4-layer Transformer + MLP head      §3.2, B.2
``gnnt-traj``             no graph, linear tokens, time PE only, MSE loss only        A.1 Tab 1
``gnnt-transformer-only`` graph encoder replaced by a linear projection               A.3 Tab 3
``gnnt-gnn-only``         Transformer replaced by an MLP over the time axis           A.3 Tab 3
``gnnt-mlp``              no GNN, no Transformer: MLP over the flattened window       A.3 Tab 3
``gnnt-random-edges``     uniform random edge set, no edge features, no edge loss     A.2 Tab 2
``gnnt-flow``             zuko MAF density head on the latent; score = NLL            A.4 Tab 4
========================  ==========================================================  =========

Presets: ``paper`` (Table 6: m = 20, L = 15, d_h = 128, GATv2 2 × 8 heads, Transformer 4 × 8
heads, AdamW 1e-3 / 1e-4, batch 256, 100 epochs), ``cpu`` and ``tiny`` (unit tests). ``cpu``
keeps m = 20 and L = 15 but uses d_h = 32, GATv2 2 × 4 heads, a 2-layer 2-head Transformer,
every 2nd window in runs of 32 consecutive windows (the GATv2 runs once per distinct frame),
at most 12,000 windows per epoch and 40 epochs (early stopping, patience 6): 100 simulated
table-setting episodes (T ≈ 369, C = 5) trained in 306 s on 2 idle cores. Every preset has
``-scene`` and ``-objects`` frame twins; ``cpu-scene`` also doubles the budget to 80 epochs
(not in the paper, issue #17): in the scene frame the 40-epoch model is undertrained, and the
GnnT ablation (docs/sensitivity.md section 5) chose the pair on tuning seed 7 and confirmed it
on held-out seed 5151.

Streaming (issue #21) is incremental (:mod:`watchdog.detectors.gnnt.stream`): a frame's GATv2
encoding is computed once and kept while the frame is in the window, and per step only the
temporal pass (with its first-layer projections cached per frame and its last layer on the
current frame's queries only) and the head run. ``scripts/bench_gnnt.py --baseline-rev``
times it against an older stream on the same model, interleaved step by step (docs/performance.md,
"GnnT streaming"): on an idle 2-core AVX2 machine, one thread, C = 8, thread CPU time per
step p50 / p99 went from 9.16 / 11.8 ms (1c0f0c5, when issue #21 was filed) to 5.48 / 7.17 ms
(``paper``) and from 3.1 / 5.83 ms to 1.33 / 2.57 ms (``cpu``). The paper preset's floor on one
such core is the temporal pass's float32 matmuls and attention (about 4.3 ms of the step).
Batch passes (training, ``score``) run the encoder layer by layer with the last layer on the
current frame's tokens only (:mod:`watchdog.detectors.gnnt.encoder`): a 40-epoch ``cpu`` fit on
100 episodes went from 1,212 to 1,951 windows/s on 2 cores.
Twenty epochs, the earlier setting, left the model undertrained (docs/ablation.md).

Failure score (prediction heads). Let ``ŷ_s[k]`` (C, 2) be the positions of step ``s + k``
predicted from the window ending at step s (k = 1..L), ``p_t`` the observed image-normalised
positions, and ``σ_{k,i}``, ``σ^e_k`` the RMS errors of horizon k on the held-out nominal
windows (per entity i, and for pair distances; all 1 when ``score_normalize`` is off). With
``K_t = {1..min(L, t)}`` the horizons of the predictions that target step t (those made at
steps t−L..t−1)::

    e_i(t)   = 1/|K_t| Σ_{k∈K_t} ‖ŷ_{t−k}[k]_i − p_{t,i}‖ / σ_{k,i}
    r_ij(t)  = 1/|K_t| Σ_{k∈K_t} | ‖ŷ_{t−k}[k]_j − ŷ_{t−k}[k]_i‖ − ‖p_{t,j} − p_{t,i}‖ | / σ^e_k
    score(t) = max_{i valid at t} e_i(t)  +  w_e · mean_{i<j, both valid at t} r_ij(t)

(``score_reduce="mean"`` averages e_i over the valid entities instead of taking the max;
``w_e = score_edge_weight``, 1 by default and 0 for the ablations trained without the edge
model, so a failure shows in both the L_pos- and the L_edge-like term, B.2 "Hypothesis").
Causality: step t uses predictions from windows ending at s < t, and the window of s holds
steps s−m+1..s only, padded before the first full window by repeating frame 0 (warm-up).
``score(0) = 0`` (nothing predicts step 0), and a step with no valid entity scores 0.

Validity (the one causal fill rule, :func:`~watchdog.core.episode.forward_fill`): the network sees
``[x · v ‖ v ‖ e]`` per node, so an unobserved entity's placeholder position never enters it;
relations to it are dropped from the graph and its tokens are masked in attention. A prediction
ŷ_s[k]_i counts in e_i(t) (and in the training loss and σ) only if i was valid at the source
step s as well as at t (pairs: both entities at both steps). Departure from the paper (B.1,
B.2): the paper interpolates gaps offline and feeds the filled positions as if observed, which
uses steps after t; here a score never depends on a position at an invalid step.
``gnnt-flow`` instead scores step t by the NLL of the latent of the window ending at t.

Attribution (issue #22, ``entity_scores``): entity i at step t gets its own node term plus its
share of the relational term,
``a_i(t) = n_i(t) + w_e · ½ Σ_{j: pair (i,j) counted} r_ij(t) / |pairs counted at t|``, with
``n_i(t) = e_i(t)`` for ``score_reduce="max"`` (the quantity the max is taken over, so the top
entity is the one that sets the node term: ``max_i n_i + Σ_i (a_i − n_i) = score``) and
``e_i(t) / |usable at t|`` for ``"mean"`` (rows then sum to the score). An entity that is not
usable at t (invalid at t, or no prediction of it from a step where it was valid) gets 0 node
term and no pair share, like the score. ``gnnt-flow`` (and any config with ``head="flow"``)
cannot attribute: the NLL of the joint window latent does not split by entity, so it raises
:class:`~watchdog.core.errors.NotAvailableError`.
Global progress ``t / T_max`` uses the fitted T_max (the longest training episode), clipped to
1, so a score never depends on the scored episode's length: prefix-invariant.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError
from watchdog.core.graph import edge_set, entity_pairs
from watchdog.detectors.gnnt.model import GnnTNet
from watchdog.detectors.gnnt.stream import (
    DenseSpatial,
    IncrementalTemporal,
    SpatialRing,
    supports_dense_spatial,
    supports_incremental,
    window_slots,
)
from watchdog.detectors.kernels import SceneFrame, end_effector_mask, norms
from watchdog.detectors.torch_detector import (
    TorchDetector,
    TrainConfig,
    WindowTensors,
    _positive,
    chunks,
)
from watchdog.detectors.windows import progress, window_frame_index

SCALE_FLOOR = 1e-4  # normalised units (≈ 0.01 px at 128 px): no division by a zero RMS

__all__ = [
    "PRESETS",
    "GnnT",
    "GnnTConfig",
    "GnnTFlow",
    "GnnTGnnOnly",
    "GnnTMLP",
    "GnnTRandomEdges",
    "GnnTTrajectory",
    "GnnTTransformerOnly",
    "prediction_scores",
]


@dataclasses.dataclass(frozen=True)
class GnnTConfig(TrainConfig):
    """GnnT architecture, loss and score settings (defaults = paper Table 6).

    Attributes:
        window: Observation window m.
        horizon: Prediction horizon L.
        hidden: Hidden dimension d_h.
        class_dim: Size of the learned class embedding e_i (B.2: 16).
        noise_std: σ of the Gaussian noise added to input coordinates in training (B.2: 0.01).
        spatial: "gat" (EGAT, B.2), "linear" (W [x ‖ e] + b, A.1/A.3) or "raw" (A.3 MLP).
        gat_layers, gat_heads: GATv2 depth and heads (2, 8).
        edges: "full" (all ordered pairs, §3.1) or "random" (A.2).
        edge_features: Feed the 5-d edge features to GATv2 (``edge_dim=5``).
        temporal: "transformer" (B.2), "mlp" (GNN-only, A.3) or "scene-mlp" (plain MLP, A.3).
        transformer_layers, transformer_heads, ff_mult, dropout: Transformer encoder (4, 8).
        pos_enc: Which of "time", "entity", "progress" PEs are added (Eq. 2).
        residual: The head predicts displacements from the current position. Off by default
            (B.2 regresses absolute positions): absolute regression has to encode where
            objects belong, so a static misplacement keeps a prediction error, while a
            residual head learns to copy a static object wherever it lies.
        head: "predict" (future positions) or "flow" (latent density, A.4).
        lambda_pos, lambda_edge: Loss weights λ_p, λ_e (§3.2).
        flow_transforms, flow_hidden, flow_weight: MAF head (A.4) and its loss weight.
        score_reduce: "max" or "mean" over entities.
        score_normalize: Divide errors by the held-out nominal RMS error per horizon and entity.
        score_edge_weight: Weight w_e of the pairwise-distance error in the score.
    """

    window: int = 20
    horizon: int = 15
    hidden: int = 128
    class_dim: int = 16
    noise_std: float = 0.01
    spatial: str = "gat"
    gat_layers: int = 2
    gat_heads: int = 8
    edges: str = "full"
    edge_features: bool = True
    temporal: str = "transformer"
    transformer_layers: int = 4
    transformer_heads: int = 8
    ff_mult: int = 4
    dropout: float = 0.1
    pos_enc: tuple[str, ...] = ("time", "entity", "progress")
    residual: bool = False
    head: str = "predict"
    lambda_pos: float = 1.0
    lambda_edge: float = 1.0
    flow_transforms: int = 3
    flow_hidden: int = 128
    flow_weight: float = 1.0
    score_reduce: str = "max"
    score_normalize: bool = True
    score_edge_weight: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()

        _positive(self, "window", "horizon", "hidden", "gat_layers", "gat_heads")
        _positive(self, "transformer_layers", "transformer_heads", "ff_mult", "flow_transforms")
        choices = {
            "spatial": ("gat", "linear", "raw"),
            "edges": ("full", "random"),
            "temporal": ("transformer", "mlp", "scene-mlp"),
            "head": ("predict", "flow"),
            "score_reduce": ("max", "mean"),
        }
        for key, ok in choices.items():
            if getattr(self, key) not in ok:
                raise ConfigError(
                    f"GnnTConfig.{key} must be one of {ok}, got {getattr(self, key)!r}"
                )
        bad = set(self.pos_enc) - {"time", "entity", "progress"}
        if bad:
            raise ConfigError(f"GnnTConfig.pos_enc has unknown entries {sorted(bad)}")
        if self.spatial == "gat" and self.hidden % self.gat_heads:
            raise ConfigError(
                f"hidden={self.hidden} is not divisible by gat_heads={self.gat_heads}"
            )
        if self.temporal == "transformer" and self.hidden % self.transformer_heads:
            raise ConfigError(
                f"hidden={self.hidden} is not divisible by transformer_heads={self.transformer_heads}"
            )
        if self.spatial == "raw" and self.temporal != "scene-mlp":
            raise ConfigError("spatial='raw' (2-d tokens) needs temporal='scene-mlp'")
        if not 0 <= self.dropout < 1 or self.noise_std < 0:
            raise ConfigError("dropout must be in [0, 1) and noise_std >= 0")
        if min(self.lambda_pos, self.lambda_edge, self.score_edge_weight) < 0:
            raise ConfigError("loss and score weights must be >= 0")


PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},  # Table 6
    "cpu": {
        "hidden": 32,
        "gat_heads": 4,
        "transformer_layers": 2,
        "transformer_heads": 2,  # head dim 16: CPU attention is much faster than with dim 8
        "ff_mult": 2,
        "dropout": 0.0,
        "epochs": 40,
        "patience": 6,
        "train_stride": 2,
        "max_windows_per_epoch": 12_000,  # bounds the cost for large datasets (10-minute budget)
        "segment": 32,
        "flow_hidden": 64,
        "flow_transforms": 2,
    },
    "tiny": {
        "window": 6,
        "horizon": 4,
        "hidden": 16,
        "gat_heads": 2,
        "transformer_layers": 1,
        "transformer_heads": 2,
        "ff_mult": 2,
        "dropout": 0.0,
        "batch_size": 64,
        "epochs": 2,
        "patience": None,
        "val_fraction": 0.25,
        "flow_transforms": 1,
        "flow_hidden": 16,
    },
}
# Scene-frame twins of every preset (issue #17: view-invariant inputs), e.g. ``cpu-scene``.
PRESETS |= {
    f"{k}-{frame}": {**v, "frame": frame}
    for k, v in list(PRESETS.items())
    for frame in ("scene", "objects")
}
# Issue #17, docs/sensitivity.md section 5: in the scene frame, 2x the cpu budget (all 80 epochs
# run; held-out loss still falling at 40) lifted table-setting step AUPR on tuning seed 7 from
# 0.74 (40 epochs) to 0.81, and held-out seed 5151 confirmed it against ``cpu``. In the image
# frame 80 epochs added only 0.01, so ``cpu`` keeps 40.
PRESETS["cpu-scene"] = {**PRESETS["cpu-scene"], "epochs": 80}


def _errors_at(
    pred: np.ndarray, pos: np.ndarray, scale: np.ndarray, edge_scale: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Normalised node (…, C) and pair (…, P) errors of predictions ``pred`` (…, C, 2) of the
    observed ``pos``; ``scale`` (…, C) and ``edge_scale`` (…, 1) are the σ of their horizons."""
    node = np.linalg.norm(pred - pos, axis=-1) / scale
    if edge_scale is None:
        return node, None
    i, j = entity_pairs(pos.shape[-2])
    dh = np.linalg.norm(pred[..., i, :] - pred[..., j, :], axis=-1)
    do = np.linalg.norm(pos[..., i, :] - pos[..., j, :], axis=-1)
    return node, np.abs(dh - do) / edge_scale


def _reduce(
    node: np.ndarray,
    edge: np.ndarray | None,
    n: np.ndarray,
    ne: np.ndarray | None,
    valid: np.ndarray,
    cfg: Any,
) -> np.ndarray:
    """Mean over the counted predictions, reduce over usable entities (and pairs); 0 where none.

    Shapes: node, n (…, C) error sums and counts; edge, ne (…, P); valid (…, C). An entity is
    usable at t when it is valid at t and at least one prediction of it was made from a step
    where it was valid.
    """
    e = node / np.maximum(n, 1)
    use = valid & (n > 0)
    if cfg.score_reduce == "max":
        s = np.where(use, e, -np.inf).max(-1)
    else:
        s = np.where(use, e, 0.0).sum(-1) / np.maximum(use.sum(-1), 1)
    s = np.where(use.any(-1), s, 0.0)
    if edge is not None and ne is not None and cfg.score_edge_weight > 0:
        i, j = entity_pairs(valid.shape[-1])
        pv = valid[..., i] & valid[..., j] & (ne > 0)
        pe = np.where(pv, edge / np.maximum(ne, 1), 0.0).sum(-1) / np.maximum(pv.sum(-1), 1)
        s = s + cfg.score_edge_weight * pe
    return np.asarray(s, dtype=np.float64)


def _entity_reduce(
    node: np.ndarray,
    edge: np.ndarray | None,
    n: np.ndarray,
    ne: np.ndarray | None,
    valid: np.ndarray,
    cfg: Any,
) -> np.ndarray:
    """Per-entity attribution (…, C) of :func:`_reduce`'s score (module docstring).

    The node term is e_i (``"max"``) or e_i / |usable| (``"mean"``); each counted pair gives
    half its share of the mean relational term to each of its two entities.
    """
    e = node / np.maximum(n, 1)
    use = valid & (n > 0)
    out = np.where(use, e, 0.0)
    if cfg.score_reduce != "max":
        out = out / np.maximum(use.sum(-1, keepdims=True), 1)
    if edge is not None and ne is not None and cfg.score_edge_weight > 0:
        i, j = entity_pairs(valid.shape[-1])
        pv = valid[..., i] & valid[..., j] & (ne > 0)
        share = np.where(pv, edge / np.maximum(ne, 1), 0.0) / np.maximum(
            pv.sum(-1, keepdims=True), 1
        )
        half = 0.5 * cfg.score_edge_weight * share  # (…, P)
        C = valid.shape[-1]
        onehot_i = np.eye(C)[i]  # (P, C)
        onehot_j = np.eye(C)[j]
        out = out + half @ onehot_i + half @ onehot_j
    return np.asarray(out, dtype=np.float64)


def _accumulate(
    e: np.ndarray, pe: np.ndarray | None, src_valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Mask errors (…, C) / (…, P) by the validity (…, C) of the step the prediction came from.

    Returns the masked node errors and their counts, then the masked pair errors and counts.

    A prediction of entity i made while i was unobserved rests on no observation of i (its
    input there is the causal placeholder, masked), so it is not counted.
    """
    node = np.where(src_valid, e, 0.0)
    if pe is None:
        return node, src_valid, None, None
    i, j = entity_pairs(src_valid.shape[-1])
    pv = src_valid[..., i] & src_valid[..., j]
    return node, src_valid, np.where(pv, pe, 0.0), pv


def prediction_scores(
    yhat: np.ndarray,
    pos: np.ndarray,
    valid: np.ndarray,
    scale: np.ndarray,
    edge_scale: np.ndarray,
    cfg: Any,
    *,
    entities: bool = False,
) -> np.ndarray:
    """Causal prediction-error score of every step (module docstring).

    Shapes::

        yhat        (S, L, C, 2)  predictions made at steps 0..S-1 (S >= T - 1)
        pos         (T, C, 2)     observed, image-normalised, float64
        valid       (T, C)
        scale       (L, C)        σ_{k,i}
        edge_scale  (L,)          σ^e_k
        return      (T,), or (T, C) the attribution when ``entities``
    """
    T, C = valid.shape
    L = yhat.shape[1]
    P = C * (C - 1) // 2
    use_edge = cfg.score_edge_weight > 0 and C > 1
    node, n = np.zeros((T, C)), np.zeros((T, C))
    edge, ne = (np.zeros((T, P)), np.zeros((T, P))) if use_edge else (None, None)
    for k in range(1, min(L, T - 1) + 1):  # predictions of step t made at t - k
        es = edge_scale[k - 1 : k] if use_edge else None
        e, pe = _errors_at(yhat[: T - k, k - 1], pos[k:], scale[k - 1], es)
        e_m, e_n, pe_m, pe_n = _accumulate(e, pe, valid[: T - k])
        node[k:] += e_m
        n[k:] += e_n
        if edge is not None and ne is not None and pe_m is not None and pe_n is not None:
            edge[k:] += pe_m
            ne[k:] += pe_n
    if entities:
        return _entity_reduce(node, edge, n, ne, valid, cfg)
    return _reduce(node, edge, n, ne, valid, cfg)


def _head_weights(head: torch.nn.Module) -> list[tuple[Any, Any] | None] | None:
    """The prediction head's (weight, bias) per ``Linear`` and None per ``ReLU``, or None
    when it holds any other module (then the stream calls ``model.predict``)."""
    out: list[tuple[Any, Any] | None] = []
    for mod in head.children():
        if isinstance(mod, torch.nn.Linear):
            bias = mod.bias.detach() if mod.bias is not None else None
            out.append((mod.weight.detach(), bias))
        elif isinstance(mod, torch.nn.ReLU):
            out.append(None)
        else:
            return None
    return out


class _GnnTStream:
    """Incremental scorer: per-frame spatial embeddings cached, one temporal pass per step.

    Each update runs the spatial encoder on the new frame only (its embedding stays in a ring
    for the m steps the frame is in the window), then the temporal part and the head on the
    window ending now (:mod:`watchdog.detectors.gnnt.stream`), and scores the step from the
    last L predictions kept in a ring. The attribution row ``entity_scores_`` is computed only
    when read.
    """

    def __init__(self, det: GnnT, template: Episode) -> None:
        self.det = det
        self.model = det.model_
        self.cfg = self.model.cfg
        H, W = template.image_size
        self.wh = np.array([W, H], dtype=np.float64)
        self.frame = SceneFrame(self.cfg.frame, end_effector_mask(det.entity_names_))
        model = self.model
        self.dense = DenseSpatial(model) if supports_dense_spatial(model) else None
        self.inc = IncrementalTemporal(model) if supports_incremental(model) else None
        self.ring = SpatialRing(self.cfg.window)  # the generic path's cache
        L, C = self.cfg.horizon, template.C
        self.preds = np.zeros((L, L, C, 2))  # slot s % L: ŷ made at step s, (L, C, 2)
        self.src_valid = np.zeros((L, C), dtype=bool)  # slot s % L: validity of step s
        self.t = 0
        self.attributes = det.can_attribute()
        # The last step's sums (node, edge, counts, pair counts, validity), for entity_scores_
        self._terms: tuple[np.ndarray, Any, np.ndarray, Any, np.ndarray] | None = None
        self._C = C
        self.head = _head_weights(model.head)
        self.pairs = entity_pairs(C)
        self.use_edge = self.cfg.score_edge_weight > 0 and C > 1
        self.horizons = np.arange(1, L + 1)  # k: the prediction of step t made at t - k

    def update(self, positions: np.ndarray, valid: np.ndarray) -> float:
        model, L = self.model, self.cfg.horizon
        p = np.asarray(positions, dtype=np.float64) / self.wh  # same op as normalized_positions
        v = np.array(valid, dtype=bool)  # a copy: kept for entity_scores_, read later
        p = self.frame.push(p, v)  # same op as _positions (to_frame)
        pt = torch.as_tensor(p, dtype=torch.float32)[None]
        vt = torch.from_numpy(v)[None]
        prog = torch.as_tensor(progress(self.t, self.det.t_max_), dtype=torch.float32)[None]
        with torch.inference_mode():
            # (C, d_h): once per frame, kept in a ring while the frame is in the window
            h = self.dense(pt[0], vt[0]) if self.dense is not None else model.spatial(pt, vt)[0]
            if self.inc is not None:
                self.inc.push(h, vt[0])
                tokens = self.inc.tokens(prog)
            else:
                self.ring.push(h=h, valid=vt[0])
                slots = window_slots(self.t, self.ring.m)
                win, wvalid = self.ring.window("h", slots), self.ring.window("valid", slots)
                tokens = model.temporal(win[None], prog, wvalid[None])
            if model.flow is not None:
                score = float(model.nll(tokens)[0])
            else:
                score = self._score_now(p, v)
                slot = self.t % L
                self.preds[slot] = self._predict(tokens[0], pt[0])
                self.src_valid[slot] = v
        self.t += 1
        return score

    def _predict(self, tokens: torch.Tensor, pos: torch.Tensor) -> np.ndarray:
        """``model.predict`` of one window: (C, d_h), (C, 2) -> (L, C, 2), its head's layers
        called as functions (the same ops, without the modules' per-call overhead)."""
        if self.head is None:
            return self.model.predict(tokens[None], pos[None])[0].numpy()
        y = tokens
        for wb in self.head:
            y = torch.relu_(y) if wb is None else F.linear(y, *wb)
        out = y.view(tokens.shape[0], self.cfg.horizon, 2).transpose(0, 1)
        return (out + pos if self.cfg.residual else out).numpy()

    def _score_now(self, p: np.ndarray, v: np.ndarray) -> float:
        """Score of the current step from the stored predictions, all horizons at once
        (:func:`_errors_at` and :func:`_accumulate` of the batch score, inlined)."""
        det, t, L = self.det, self.t, self.cfg.horizon
        n = min(t, L)
        self._terms = None
        if n == 0:  # nothing predicts the first step
            return 0.0
        k = self.horizons[:n]
        slots = (t - k) % L
        diag = self.preds[slots, k - 1]  # (n, C, 2): ŷ_{t-k}[k] for k = 1..n
        src = self.src_valid[slots]  # (n, C) validity of the steps the predictions came from
        node = norms(diag - p) / det.scale_[:n]
        node_sum = np.where(src, node, 0.0).sum(0)
        edge_sum = n_pairs = None
        if self.use_edge:
            i, j = self.pairs
            dh = norms(diag[:, i] - diag[:, j])  # (n, P)
            do = norms(p[i] - p[j])
            pe = np.abs(dh - do) / det.edge_scale_[:n, None]
            pv = src[:, i] & src[:, j]
            edge_sum, n_pairs = np.where(pv, pe, 0.0).sum(0), pv.sum(0)
        self._terms = (node_sum, edge_sum, src.sum(0), n_pairs, v)
        return float(_reduce(*self._terms, self.cfg))

    @property
    def entity_scores_(self) -> np.ndarray | None:
        """(C,) attribution of the last step (None before the first update or if not
        attributing): computed from the last step's sums when read."""
        if not self.attributes or self.t == 0:
            return None
        if self._terms is None:
            return np.zeros(self._C)
        return _entity_reduce(*self._terms, self.cfg)


class GnnT(TorchDetector):
    """GnnT failure detector (paper §3.2): prediction error of a GATv2 + Transformer model.

    Args: see :class:`~watchdog.detectors.torch_detector.TorchDetector` (preset, config, epochs, seed, device,
    progress); ``config`` overrides fields of :class:`GnnTConfig`.

    Fitted attributes: ``model_`` (CPU float32 :class:`~watchdog.detectors.gnnt.model.GnnTNet`),
    ``t_max_``, ``entity_classes_``, ``scale_`` (L, C), ``edge_scale_`` (L,), ``history_``.

    Shapes::

        score(episode)  (T,)
        stream.update   positions (C, 2) pixels, valid (C,) -> float
    """

    name: ClassVar[str] = "gnnt"
    config_cls = GnnTConfig
    presets: ClassVar[Mapping[str, Mapping[str, Any]]] = PRESETS

    scale_: np.ndarray
    edge_scale_: np.ndarray

    def _window_spec(self, cfg: Any) -> tuple[int, int]:
        return cfg.window, cfg.horizon

    def _build_model(self, cfg: Any, C: int, train: WindowTensors | None) -> GnnTNet:
        edges = torch.as_tensor(edge_set(C, cfg.edges, seed=self.seed))  # graph stage (§3.1, A.2)
        return GnnTNet(cfg, torch.tensor(self.entity_classes_), self.n_classes_, edges)

    def _loss(
        self, model: Any, batch: dict[str, torch.Tensor], gen: torch.Generator | None
    ) -> torch.Tensor:
        cfg = model.cfg
        fpos = batch["fpos"]  # the distinct frames of the batch's windows
        if gen is not None and cfg.noise_std > 0:  # B.2: x + ε, ε ~ N(0, σ² I), training only
            fpos = fpos + cfg.noise_std * torch.randn(fpos.shape, generator=gen).to(fpos.device)
        yhat, tokens = model(fpos, batch["fvalid"], batch["inv"], batch["progress"])
        y, yv = batch["y"], _target_mask(batch)
        loss = cfg.lambda_pos * _position_loss(yhat, y, yv)
        if cfg.lambda_edge > 0 and y.shape[2] > 1:
            loss = loss + cfg.lambda_edge * _edge_loss(yhat, y, yv)
        if model.flow is not None:  # A.4, Eq. 4 on the (detached) latent, per dimension
            loss = loss + cfg.flow_weight * model.nll(tokens.detach()).mean() / cfg.hidden
        return loss

    def _after_fit(self, cfg: Any, model: Any, held_out: WindowTensors) -> None:
        """σ_{k,i} and σ^e_k: RMS errors of the held-out nominal windows per horizon (score)."""
        L, C = cfg.horizon, len(self.entity_classes_)
        self.scale_ = np.ones((L, C))
        self.edge_scale_ = np.ones(L)
        if not cfg.score_normalize or model.flow is not None:
            return
        sq, cnt = np.zeros((L, C)), np.zeros((L, C))
        esq, ecnt = np.zeros(L), np.zeros(L)
        i, j = entity_pairs(C)
        with torch.inference_mode():
            for sl in chunks(held_out.n, 1024):
                b = held_out.batch(torch.arange(sl.start, sl.stop))
                yhat, _ = model(b["fpos"], b["fvalid"], b["inv"], b["progress"])
                yh, y = yhat.double().numpy(), b["y"].double().numpy()
                yv = _target_mask(b).numpy()
                e2 = ((yh - y) ** 2).sum(-1)
                sq += np.where(yv, e2, 0).sum(0)
                cnt += yv.sum(0)
                if C > 1:
                    dh = np.linalg.norm(yh[..., i, :] - yh[..., j, :], axis=-1)
                    do = np.linalg.norm(y[..., i, :] - y[..., j, :], axis=-1)
                    pv = yv[..., i] & yv[..., j]
                    esq += np.where(pv, (dh - do) ** 2, 0).sum((0, 2))
                    ecnt += pv.sum((0, 2))
        rms = np.sqrt(sq / np.maximum(cnt, 1))
        fallback = np.sqrt(sq.sum() / max(cnt.sum(), 1))
        self.scale_ = np.maximum(np.where(cnt > 0, rms, fallback), SCALE_FLOOR)
        self.edge_scale_ = np.maximum(np.sqrt(esq / np.maximum(ecnt, 1)), SCALE_FLOOR)

    def _extra_tensors(self) -> dict[str, torch.Tensor]:
        return {
            "scale": torch.as_tensor(self.scale_),
            "edge_scale": torch.as_tensor(self.edge_scale_),
        }

    def _load_extra(self, tensors: dict[str, torch.Tensor]) -> None:
        self.scale_ = tensors["scale"].double().numpy()
        self.edge_scale_ = tensors["edge_scale"].double().numpy()

    # ------------------------------------------------------------ scoring
    supports_entity_scores: ClassVar[bool] = True

    def can_attribute(self) -> bool:
        """False for the flow head (its NLL does not split by entity; module docstring)."""
        model = getattr(self, "model_", None)
        if model is not None:
            return model.flow is None
        return self.resolved_config().head != "flow"

    def _outputs(self, episode: Episode) -> np.ndarray:
        """(T,) NLL for the flow head, else (S, L, C, 2) predictions of every window."""
        model = self.model_
        cfg = model.cfg
        T = episode.T
        pos = torch.as_tensor(self._positions(episode), dtype=torch.float32)
        idx = torch.as_tensor(window_frame_index(T, cfg.window))
        prog = torch.as_tensor(progress(np.arange(T), self.t_max_), dtype=torch.float32)
        flow = model.flow is not None
        S = T if flow else max(T - 1, 1)  # the last step's prediction targets no observed step
        out = np.zeros(S) if flow else np.zeros((S, cfg.horizon, episode.C, 2))
        valid = torch.tensor(episode.valid)
        with torch.inference_mode():
            h = model.spatial(pos, valid)  # once per frame
            for sl in chunks(S, 256):  # all windows stacked, in chunks
                tokens = model.temporal(h[idx[sl]], prog[sl], valid[idx[sl]])
                if flow:
                    out[sl] = model.nll(tokens).double().numpy()
                else:
                    out[sl] = model.predict(tokens, pos[sl]).double().numpy()
        return out

    def _score(self, episode: Episode) -> np.ndarray:
        out = self._outputs(episode)
        if self.model_.flow is not None:
            return out
        return prediction_scores(
            out,
            self._positions(episode),
            episode.valid,
            self.scale_,
            self.edge_scale_,
            self.model_.cfg,
        )

    def _entity_scores(self, episode: Episode) -> np.ndarray:
        return prediction_scores(
            self._outputs(episode),
            self._positions(episode),
            episode.valid,
            self.scale_,
            self.edge_scale_,
            self.model_.cfg,
            entities=True,
        )

    def stream(self, template: Episode) -> _GnnTStream:
        """Incremental scorer equal to ``score`` (to float32 batching reassociation)."""
        self._check_episode(template)
        return _GnnTStream(self, template)


def _target_mask(batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """(B, L, C) targets that count: valid at the target and at the window's last step."""
    src = batch["fvalid"][batch["inv"][:, -1]]  # (B, C) validity of the source step
    return batch["yv"] & src[:, None, :]


def _position_loss(yhat: torch.Tensor, y: torch.Tensor, yv: torch.Tensor) -> torch.Tensor:
    """L_pos: MSE over valid future positions, (B, L, C, 2)."""
    m = yv.to(yhat.dtype)
    return (((yhat - y) ** 2).sum(-1) * m).sum() / (2 * m.sum()).clamp_min(1.0)


def _edge_loss(yhat: torch.Tensor, y: torch.Tensor, yv: torch.Tensor) -> torch.Tensor:
    """L_edge: predicted vs observed pairwise offsets and distances over valid pairs."""
    C = y.shape[2]
    i, j = (torch.tensor(a, device=y.device) for a in entity_pairs(C))
    oh, o = yhat[:, :, j] - yhat[:, :, i], y[:, :, j] - y[:, :, i]
    dh = torch.sqrt((oh**2).sum(-1) + 1e-12)
    d = torch.sqrt((o**2).sum(-1) + 1e-12)
    m = (yv[:, :, i] & yv[:, :, j]).to(yhat.dtype)
    per = ((oh - o) ** 2).sum(-1) / 2 + (dh - d) ** 2
    return (per * m).sum() / (2 * m.sum()).clamp_min(1.0)


# ---------------------------------------------------------------------------- ablations
class GnnTTrajectory(GnnT):
    """Trajectory Transformer (A.1, Table 1): no graph, h = W [x ‖ e] + b, time PE, MSE only."""

    name: ClassVar[str] = "gnnt-traj"
    variant: ClassVar[Mapping[str, Any]] = {
        "spatial": "linear",
        "pos_enc": ("time",),
        "lambda_edge": 0.0,
        "score_edge_weight": 0.0,
    }


class GnnTTransformerOnly(GnnT):
    """Transformer-only (A.3, Table 3): the graph encoder replaced by a linear projection."""

    name: ClassVar[str] = "gnnt-transformer-only"
    variant: ClassVar[Mapping[str, Any]] = {"spatial": "linear"}


class GnnTGnnOnly(GnnT):
    """GNN-only (A.3, Table 3): GATv2 per frame, then an MLP over the time-concatenated tokens."""

    name: ClassVar[str] = "gnnt-gnn-only"
    variant: ClassVar[Mapping[str, Any]] = {"temporal": "mlp"}


class GnnTMLP(GnnT):
    """Plain MLP (A.3, Table 3): the window's kinematics flattened, no GNN, no Transformer."""

    name: ClassVar[str] = "gnnt-mlp"
    variant: ClassVar[Mapping[str, Any]] = {
        "spatial": "raw",
        "temporal": "scene-mlp",
        "pos_enc": (),
    }


class GnnTRandomEdges(GnnT):
    """Random edges (A.2, Table 2 "w/o Edge model"): E pairs drawn uniformly from V × V (fixed
    by the seed), GATv2 without edge features, no edge-consistency loss."""

    name: ClassVar[str] = "gnnt-random-edges"
    variant: ClassVar[Mapping[str, Any]] = {
        "edges": "random",
        "edge_features": False,
        "lambda_edge": 0.0,
        "score_edge_weight": 0.0,
    }


class GnnTFlow(GnnT):
    """Density head (A.4, Table 4): a zuko MAF on the mean last-step token; score = NLL."""

    name: ClassVar[str] = "gnnt-flow"
    variant: ClassVar[Mapping[str, Any]] = {"head": "flow"}
