"""Incremental temporal pass of GnnT's stream (paper §3.2, B.2; issue #21).

The stream scores one window per step. Each frame's spatial (GATv2) encoding is computed once,
when the frame arrives, and kept in a ring for the m steps it stays in the window; only the
temporal part runs per step. The Transformer cannot reuse its own activations across steps:
every token of the window gets the current step's ``PE_global(t / T_max)`` and a ``PE_time(τ)``
that shifts as the window slides (Eq. 2), so all m·C tokens change at every step. What is
reused is what is linear in the per-frame term:

* the first layer's query/key/value projection splits as
  ``W (h_s + PE_obj) + W PE_time(τ) + (W PE_global(t) + b)``: the first term is computed once
  per frame (cached with the frame), the second once per stream, the third once per step;
* only the last C tokens (the current frame) leave the encoder (B.2), so the last layer computes
  keys and values of all m·C tokens but queries, the output projection, the feed-forward block
  and the norms only for those C tokens.

The window's cached tensors sit in a doubled ring (:class:`WindowRing`), so a window is a
contiguous view and no gather runs per step; the layers' weights are read once and the layers
run as functions, not modules. Attention is
:func:`torch.nn.functional.scaled_dot_product_attention` (the fused CPU kernel), on strided
head views of the projections, with the key-padding rule of
:meth:`~watchdog.detectors.gnnt.model.GnnTNet.temporal`: tokens of missing entities are not
attended to, and a window with no valid token attends to all of them.
The result equals the batch pass (``GnnTNet.temporal`` over the same window, itself equal to
:class:`torch.nn.TransformerEncoder`) up to float32 reassociation; ``tests/test_gnnt.py``
checks it. Models this does not cover (an MLP temporal stage, A.3, or a pre-norm / non-ReLU
layer) keep the per-window :meth:`~watchdog.detectors.gnnt.model.GnnTNet.temporal` over the
cached spatial embeddings.

Shapes::

    frame h     (C, d_s)      spatial embedding of one frame
    ring        (m, C, ...)   SpatialRing (generic path): slot s % m holds frame s
    window ring (2m, C, ...)  WindowRing: rows s % m and s % m + m hold frame s
    tokens      (1, C, d_h)   last-step tokens

Where a step's time goes (``paper`` preset, C = 8, one thread, 2-core AVX2 machine, thread
CPU time): about two thirds is the matmuls and the attention kernel of the temporal pass
(≈ 190 MFLOP of matmuls, which one core runs at the ≈ 80-90 GFLOP/s of a large matmul, and
three full 160-token attentions), about 15 % the rest of that pass (norms, additions, per-op
overhead), about 10 % the dense GATv2 of the new frame and 10 % the head and the score.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from watchdog.core.graph import edge_features, node_features
from watchdog.detectors.gnnt.encoder import supports_layerwise
from watchdog.detectors.gnnt.model import PROGRESS_SCALE, GnnTNet
from watchdog.detectors.torch_detector import sinusoid


def supports_incremental(model: GnnTNet) -> bool:
    """True when :class:`IncrementalTemporal` reproduces ``model.temporal``: a post-norm ReLU
    Transformer encoder without extra biases or zero attention (PyTorch's defaults), the
    layers the batch pass also runs as functions (``gnnt.encoder.supports_layerwise``)."""
    return model.encoder is not None and supports_layerwise(model.encoder)


def supports_dense_spatial(model: GnnTNet) -> bool:
    """True when :class:`DenseSpatial` reproduces ``model.spatial``: GATv2 on the full edge
    set (all ordered pairs, §3.1) with PyG's defaults (self-loops with mean-filled attributes,
    separate source/target weights, concatenated heads, no residual)."""
    cfg = model.cfg
    if cfg.spatial != "gat" or cfg.edges != "full":
        return False
    return all(
        c.add_self_loops
        and c.fill_value == "mean"
        and not c.share_weights
        and c.concat
        and c.res is None
        and (c.lin_edge is not None) == bool(cfg.edge_features)
        for c in model.convs
    )


class DenseSpatial:
    """GnnT's spatial encoder on one frame as dense (C, C) attention (same math as PyG).

    ``GnnTNet.spatial`` builds the frame's graph and runs PyTorch Geometric's ``GATv2Conv``,
    whose per-call bookkeeping (self-loop removal and insertion, gathers, scatter-softmax)
    costs more than the arithmetic on a graph of C ≤ 10 nodes. On the full edge set the
    graph plus self-loops is every (target i, source j) pair, so the same GATv2 equations
    (Brody et al.; paper Eq. 1, B.2) are evaluated here on (C, C) tensors with the layers'
    own weights: ``α_ij = softmax_j(aᵀ LeakyReLU(W_r x_i + W_l x_j + W_e e_ij))`` over the
    unmasked relations and the self-loop, whose attribute is the mean of the node's incoming
    kept edges' attributes (PyG's ``fill_value="mean"``, 0 when none is kept), then
    ``h_i = ELU(Σ_j α_ij W_l x_j + b)``. The edge attributes come from the graph stage
    (:func:`watchdog.core.graph.edge_features`). ``tests/test_gnnt.py`` checks it against
    ``GnnTNet.spatial``.

    Per frame the cost is per-op overhead, not arithmetic, so the ops are few: ``W_l`` and
    ``W_r`` of a layer are one matmul, ``W_e`` of all layers one matmul of the attributes, and
    the masks of a validity pattern are built once and reused while it lasts.
    """

    def __init__(self, model: GnnTNet) -> None:
        assert supports_dense_spatial(model) and model.class_emb is not None
        self.model = model
        C = model.C
        with torch.no_grad():
            self.emb = model.class_emb(model.classes).detach()  # (C, 16) class embeddings
            self.layers = [_GATv2Weights(conv) for conv in model.convs]
            # (Σ H·F, 5): every layer's W_e, one matmul of the attributes
            self.w_edge = (
                torch.cat([_lin_edge(conv).weight.detach() for conv in model.convs])
                if model.cfg.edge_features
                else None
            )
        j, i = torch.meshgrid(torch.arange(C), torch.arange(C), indexing="xy")
        self.pairs = torch.stack([j.reshape(-1), i.reshape(-1)])  # (2, C·C): (source j, target i)
        self.off_diag = ~torch.eye(C, dtype=torch.bool)
        self._masks: dict[bytes, tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]] = {}

    def _masks_of(
        self, valid: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(C,) validity -> the kept relations (C, C, 1) as float, their count per target
        (C, 1) (at least 1), and the (C, C, 1) pairs no attention reaches (None: none)."""
        key = valid.numpy().tobytes()
        hit = self._masks.get(key)
        if hit is None:
            keep = valid[:, None] & valid[None, :] & self.off_diag  # (i, j): relations kept
            kf = keep[..., None].to(torch.float32)
            allowed = keep | ~self.off_diag  # kept relations and the self-loops
            blocked = None if bool(allowed.all()) else ~allowed[..., None]
            if len(self._masks) >= 64:  # bounded: validity patterns change rarely
                self._masks.clear()
            hit = self._masks[key] = (kf, kf.sum(1).clamp_min(1.0), blocked)
        return hit

    def __call__(self, pos: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """(C, 2) positions, (C,) validity -> (C, d_h) spatial embedding."""
        C = pos.shape[0]
        x = torch.cat([node_features(pos, valid), self.emb], dim=-1)  # v0 = [x·v ‖ v ‖ e]
        kf, n_kept, blocked = self._masks_of(valid)
        edge = None
        if self.w_edge is not None:
            attr = edge_features(pos, self.pairs).reshape(C, C, -1)  # [i, j]: edge j -> i
            loop = (attr * kf).sum(1) / n_kept  # mean of kept incoming edges
            attr = torch.where(self.off_diag[..., None], attr, loop[:, None, :])
            edge = F.linear(attr, self.w_edge)  # (C, C, Σ H·F): W_e e_ij of every layer
        start = 0
        for w in self.layers:
            e = None
            if edge is not None:
                e = edge[..., start : start + w.width]
                start += w.width
            x = _gatv2_dense(w, x, e, blocked)
        return x


def _lin_edge(conv: Any) -> Any:
    """A ``GATv2Conv``'s edge projection (typed loosely: ``nn.Module.__getattr__``)."""
    return conv.lin_edge


class _GATv2Weights:
    """One ``GATv2Conv``'s parameters as the dense step uses them: ``[W_l; W_r]`` stacked."""

    def __init__(self, conv: Any) -> None:
        self.heads, self.out = int(conv.heads), int(conv.out_channels)
        self.width = self.heads * self.out
        lin_l, lin_r = conv.lin_l, conv.lin_r
        self.w_lr = torch.cat([lin_l.weight, lin_r.weight]).detach()  # (2·H·F, in)
        self.b_lr = torch.cat([lin_l.bias, lin_r.bias]).detach() if lin_l.bias is not None else None
        self.att = conv.att.detach()  # (1, H, F)
        self.bias = conv.bias.detach() if conv.bias is not None else None
        self.slope = float(conv.negative_slope)


def _gatv2_dense(
    w: _GATv2Weights, x: torch.Tensor, e: torch.Tensor | None, blocked: torch.Tensor | None
) -> torch.Tensor:
    """ELU of one ``GATv2Conv`` on a dense graph: (C, in), (C, C, H·F) | None -> (C, H·F).

    ``e`` [i, j]: ``W_e e_ij``; ``blocked`` (C, C, 1): pairs that get no attention.
    """
    H, Fo = w.heads, w.out
    C = x.shape[0]
    xlr = F.linear(x, w.w_lr, w.b_lr)  # (C, 2·H·F)
    xl = xlr[:, : H * Fo].view(C, H, Fo)  # source side (x_j)
    xr = xlr[:, H * Fo :].view(C, H, Fo)  # target side (x_i)
    s = xr[:, None] + xl[None, :]  # (i, j, H, F): x_i + x_j
    if e is not None:
        s += e.view(C, C, H, Fo)
    logit = (F.leaky_relu_(s, w.slope) * w.att).sum(-1)  # (i, j, H)
    if blocked is not None:
        logit = logit.masked_fill_(blocked, float("-inf"))
    alpha = torch.softmax(logit, dim=1)
    out = (alpha[..., None] * xl[None]).sum(1).view(C, H * Fo)  # Σ_j α_ij W_l x_j
    if w.bias is not None:
        out += w.bias
    return F.elu_(out)


def window_slots(t: int, m: int) -> torch.Tensor:
    """(m,) ring slots of the window ending at step t, oldest first: frames
    ``max(s, 0)`` for s = t−m+1..t (the warm-up repeats frame 0, like ``window_frame_index``)."""
    return torch.arange(t - m + 1, t + 1).clamp_min(0) % m


class SpatialRing:
    """The last m frames' cached tensors, one (m, C, ...) buffer per name."""

    def __init__(self, m: int) -> None:
        self.m = m
        self.t = -1  # step of the newest frame
        self.buf: dict[str, torch.Tensor] = {}

    def push(self, **items: torch.Tensor) -> None:
        self.t += 1
        slot = self.t % self.m
        for name, x in items.items():
            if name not in self.buf:
                self.buf[name] = x.new_zeros((self.m, *x.shape))
            self.buf[name][slot] = x

    def window(self, name: str, slots: torch.Tensor) -> torch.Tensor:
        """(m, C, ...) the window's items of ``name``, oldest first."""
        return self.buf[name].index_select(0, slots)


class WindowRing:
    """The last m frames' tensors in a doubled ring, so that a window is one contiguous view.

    Frame s is written to rows ``s % m`` and ``s % m + m`` of a (2m, ...) buffer per name: the
    m frames ending at step t are then rows ``(t + 1) % m`` .. ``(t + 1) % m + m − 1``, oldest
    first, a view with no gather per step. The first frame fills every row, so before the
    first full window the window repeats frame 0 (the warm-up of ``window_frame_index``).
    """

    def __init__(self, m: int) -> None:
        self.m = m
        self.t = -1  # step of the newest frame
        self.buf: dict[str, torch.Tensor] = {}

    def push(self, **items: torch.Tensor) -> None:
        self.t += 1
        m, slot = self.m, self.t % self.m
        for name, x in items.items():
            if self.t == 0:
                self.buf[name] = x.expand(2 * m, *x.shape).clone()
            else:
                buf = self.buf[name]
                buf[slot] = x
                buf[slot + m] = x

    def window(self, name: str) -> torch.Tensor:
        """(m, C, ...) the window's items of ``name``, oldest first (a view)."""
        start = (self.t + 1) % self.m
        return self.buf[name][start : start + self.m]


class _LayerWeights:
    """One post-norm encoder layer's parameters, read once (the step calls no ``nn.Module``).

    The input projection is split into query and key/value rows, and the head count kept, so
    the step needs no slicing or attribute lookups per call.
    """

    def __init__(self, layer: nn.TransformerEncoderLayer) -> None:
        attn = layer.self_attn
        d = attn.embed_dim
        self.heads = int(attn.num_heads)
        w, b = attn.in_proj_weight.detach(), attn.in_proj_bias.detach()
        self.w_in, self.b_in = w, b
        self.w_q, self.b_q, self.w_kv, self.b_kv = w[:d], b[:d], w[d:], b[d:]
        self.w_out, self.b_out = attn.out_proj.weight.detach(), _detach(attn.out_proj.bias)
        self.w1, self.b1 = layer.linear1.weight.detach(), _detach(layer.linear1.bias)
        self.w2, self.b2 = layer.linear2.weight.detach(), _detach(layer.linear2.bias)
        n1, n2 = layer.norm1, layer.norm2
        self.ln1 = (n1.normalized_shape, _detach(n1.weight), _detach(n1.bias), n1.eps)
        self.ln2 = (n2.normalized_shape, _detach(n2.weight), _detach(n2.bias), n2.eps)


def _detach(x: torch.Tensor | None) -> torch.Tensor | None:
    return None if x is None else x.detach()


class IncrementalTemporal:
    """Stepwise twin of ``GnnTNet.temporal`` for one window per step (module docstring).

    :meth:`push` a frame's spatial embedding and validity, then :meth:`tokens` gives the
    last-step tokens of the window ending at that frame. Run under ``torch.inference_mode``.
    """

    def __init__(self, model: GnnTNet) -> None:
        assert supports_incremental(model) and model.encoder is not None
        cfg = model.cfg
        self.model = model
        self.m = m = int(cfg.window)
        self.layers = [_LayerWeights(layer) for layer in model.encoder.layers]
        first = self.layers[0]
        self.w_in = first.w_in  # (3d, d)
        d = self.w_in.shape[1]
        self.d = d
        self.pe_obj = model.entity_pe.weight.detach() if model.entity_pe is not None else None
        self.use_progress = "progress" in cfg.pos_enc
        # Per-position terms of the layer-1 input and projection, once per stream:
        # PE_time(τ) (m, 1, d) and W PE_time(τ) + b (m, 1, 3d); the step adds PE_global(t).
        if "time" in cfg.pos_enc:
            pe_time = model.pe_time[:m]
            self.z_pos = pe_time[:, None, :]
            self.qkv_pos = (F.linear(pe_time, self.w_in) + first.b_in)[:, None, :]
        else:
            self.z_pos = torch.zeros(m, 1, d)
            self.qkv_pos = first.b_in.expand(m, 1, 3 * d)
        self.ring = WindowRing(m)

    def push(self, h: torch.Tensor, valid: torch.Tensor) -> None:
        """Cache frame terms: (C, d) spatial embedding, (C,) validity."""
        u = h + self.pe_obj if self.pe_obj is not None else h  # per-frame part of the token
        self.ring.push(u=u, qkv=F.linear(u, self.w_in), valid=valid)

    def tokens(self, prog: torch.Tensor) -> torch.Tensor:
        """(1,) progress of the newest frame -> (1, C, d) last-step tokens."""
        ring, m, d = self.ring, self.m, self.d
        u = ring.window("u")  # (m, C, d): h + PE_obj
        C = u.shape[1]
        N = m * C
        z_add, qkv_add = self.z_pos, self.qkv_pos
        if self.use_progress:
            g = sinusoid(prog * PROGRESS_SCALE, d)  # (1, d) PE_global(t / T_max)
            z_add = z_add + g
            qkv_add = qkv_add + F.linear(g, self.w_in)
        # Layer-1 input h + PE_obj + PE_time + PE_global (GnnTNet.temporal, Eq. 2), and its
        # projection W (h + PE_obj) (cached per frame) + (W PE_time + b) + W PE_global.
        x = torch.add(u, z_add).view(N, d)
        qkv = torch.add(ring.window("qkv"), qkv_add).view(N, 3 * d)
        valid = ring.window("valid")
        mask = None if bool(valid.all()) or not bool(valid.any()) else valid.view(1, 1, 1, N)
        last = len(self.layers) - 1
        for k, layer in enumerate(self.layers):
            x = _layer(layer, x, qkv if k == 0 else None, mask, C if k == last else None)
        return x[None]

    def __len__(self) -> int:
        return self.ring.t + 1


def _layer(
    w: _LayerWeights,
    x: torch.Tensor,
    qkv: torch.Tensor | None,
    mask: torch.Tensor | None,
    keep: int | None,
) -> torch.Tensor:
    """One post-norm encoder layer (eval: no dropout) on (N, d) tokens.

    ``qkv`` (N, 3d): the input projection, when already computed. ``keep``: return only the
    last ``keep`` tokens (their queries alone are computed). ``mask`` (1, 1, 1, N) bool, True
    where a key is attended to. The heads are strided views of the projections: the CPU
    attention kernel reads them in place (making them contiguous first measured no faster).
    """
    N, d = x.shape
    H, dh = w.heads, d // w.heads
    res = x
    if qkv is None and keep is not None:  # keys and values of all tokens, queries of the kept
        kv = F.linear(x, w.w_kv, w.b_kv).view(1, N, 2, H, dh)
        k, v = kv[:, :, 0].transpose(1, 2), kv[:, :, 1].transpose(1, 2)
        res = x[-keep:]
        q = F.linear(res, w.w_q, w.b_q).view(1, keep, H, dh).transpose(1, 2)
    else:
        if qkv is None:
            qkv = F.linear(x, w.w_in, w.b_in)
        heads = qkv.view(1, N, 3, H, dh)
        q, k, v = (heads[:, :, i].transpose(1, 2) for i in range(3))  # (1, H, N, d / H)
        if keep is not None:
            q, res = q[:, :, -keep:], x[-keep:]
    n = res.shape[0]
    o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)  # (1, H, n, d / H)
    o = F.linear(o.transpose(1, 2).reshape(n, d), w.w_out, w.b_out)
    y = F.layer_norm(res + o, *w.ln1)
    f = F.linear(torch.relu_(F.linear(y, w.w1, w.b1)), w.w2, w.b2)
    return F.layer_norm(y + f, *w.ln2)
