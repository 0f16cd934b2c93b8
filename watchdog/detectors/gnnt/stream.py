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

Attention is :func:`torch.nn.functional.scaled_dot_product_attention` (the fused CPU kernel),
with the key-padding rule of :meth:`~watchdog.detectors.gnnt.model.GnnTNet.temporal`: tokens of
missing entities are not attended to, and a window with no valid token attends to all of them.
The result equals the batch encoder (:class:`torch.nn.TransformerEncoder` over the same
window) up to float32 reassociation; ``tests/test_gnnt.py`` checks it, and the batch path is
untouched. Models this does not cover (an MLP temporal stage, A.3, or a pre-norm / non-ReLU
layer) keep the per-window :meth:`~watchdog.detectors.gnnt.model.GnnTNet.temporal` over the
cached spatial embeddings.

Shapes::

    frame h     (C, d_s)     spatial embedding of one frame
    ring        (m, C, ...)  slot s % m holds frame s
    tokens      (1, C, d_h)  last-step tokens
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from watchdog.core.graph import edge_features, node_features
from watchdog.detectors.gnnt.model import PROGRESS_SCALE, GnnTNet
from watchdog.detectors.torch_detector import sinusoid


def supports_incremental(model: GnnTNet) -> bool:
    """True when :class:`IncrementalTemporal` reproduces ``model.temporal``: a post-norm ReLU
    Transformer encoder without extra biases or zero attention (PyTorch's defaults)."""
    if model.encoder is None:
        return False
    for layer in model.encoder.layers:
        attn = layer.self_attn
        if (
            layer.norm_first
            or layer.activation_relu_or_gelu != 1  # 1 = ReLU
            or not attn._qkv_same_embed_dim
            or attn.bias_k is not None
            or attn.add_zero_attn
            or attn.in_proj_bias is None
        ):
            return False
    return model.encoder.norm is None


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
    """

    def __init__(self, model: GnnTNet) -> None:
        assert supports_dense_spatial(model) and model.class_emb is not None
        self.model = model
        C = model.C
        self.emb = model.class_emb(model.classes)  # (C, 16) class embeddings, constant
        j, i = torch.meshgrid(torch.arange(C), torch.arange(C), indexing="xy")
        self.pairs = torch.stack([j.reshape(-1), i.reshape(-1)])  # (2, C·C): (source j, target i)
        self.off_diag = ~torch.eye(C, dtype=torch.bool)

    def __call__(self, pos: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """(C, 2) positions, (C,) validity -> (C, d_h) spatial embedding."""
        C = pos.shape[0]
        x = torch.cat([node_features(pos, valid), self.emb], dim=-1)  # v0 = [x·v ‖ v ‖ e]
        keep = valid[:, None] & valid[None, :] & self.off_diag  # (i, j): relations kept
        attr = None
        if self.model.cfg.edge_features:
            attr = edge_features(pos, self.pairs).reshape(C, C, -1)  # [i, j]: edge j -> i
            kf = keep[..., None].to(attr.dtype)
            loop = (attr * kf).sum(1) / kf.sum(1).clamp_min(1.0)  # mean of kept incoming edges
            attr = torch.where(self.off_diag[..., None], attr, loop[:, None, :])
        allowed = keep | ~self.off_diag  # kept relations and the self-loops
        for conv in self.model.convs:
            x = F.elu(_gatv2_dense(conv, x, attr, allowed))
        return x


def _gatv2_dense(
    conv: Any, x: torch.Tensor, attr: torch.Tensor | None, allowed: torch.Tensor
) -> torch.Tensor:
    """One ``GATv2Conv`` on a dense graph: (C, in), (C, C, 5) | None, (C, C) -> (C, H·F)."""
    H, Fo = conv.heads, conv.out_channels
    C = x.shape[0]
    xl = conv.lin_l(x).view(C, H, Fo)  # source side (x_j)
    xr = conv.lin_r(x).view(C, H, Fo)  # target side (x_i)
    s = xr[:, None] + xl[None, :]  # (i, j, H, F): x_i + x_j
    if attr is not None:
        s = s + conv.lin_edge(attr).view(C, C, H, Fo)
    logit = (F.leaky_relu(s, conv.negative_slope) * conv.att).sum(-1)  # (i, j, H)
    alpha = torch.softmax(logit.masked_fill(~allowed[..., None], float("-inf")), dim=1)
    out = torch.einsum("ijh,jhf->ihf", alpha, xl).reshape(C, H * Fo)
    return out + conv.bias if conv.bias is not None else out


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


class IncrementalTemporal:
    """Stepwise twin of ``GnnTNet.temporal`` for one window per step (module docstring).

    :meth:`push` a frame's spatial embedding and validity, then :meth:`tokens` gives the
    last-step tokens of the window ending at that frame. Run under ``torch.inference_mode``.
    """

    def __init__(self, model: GnnTNet) -> None:
        assert supports_incremental(model) and model.encoder is not None
        cfg = model.cfg
        self.model = model
        self.m = int(cfg.window)
        self.layers: list[nn.TransformerEncoderLayer] = list(model.encoder.layers)
        first = self.layers[0].self_attn
        self.w_in = first.in_proj_weight.detach()  # (3d, d)
        self.b_in = first.in_proj_bias.detach()
        d = self.w_in.shape[1]
        self.d = d
        self.pe_obj = model.entity_pe.weight.detach() if model.entity_pe is not None else None
        self.use_progress = "progress" in cfg.pos_enc
        self.pe_time = model.pe_time[: self.m] if "time" in cfg.pos_enc else None
        # W PE_time(τ), once per stream: (m, 3d)
        self.qkv_time = F.linear(self.pe_time, self.w_in) if self.pe_time is not None else None
        self.ring = SpatialRing(self.m)
        self.slots = [window_slots(t, self.m) for t in range(2 * self.m)]

    def push(self, h: torch.Tensor, valid: torch.Tensor) -> None:
        """Cache frame terms: (C, d) spatial embedding, (C,) validity."""
        u = h + self.pe_obj if self.pe_obj is not None else h  # per-frame part of the token
        self.ring.push(h=h, u=u, qkv=F.linear(u, self.w_in), valid=valid)

    def _slots(self) -> torch.Tensor:
        t, m = self.ring.t, self.m
        return self.slots[t if t < m else m + t % m]

    def tokens(self, prog: torch.Tensor) -> torch.Tensor:
        """(1,) progress of the newest frame -> (1, C, d) last-step tokens."""
        ring, m, d = self.ring, self.m, self.d
        slots = self._slots()
        h = ring.window("h", slots)  # (m, C, d)
        C = h.shape[1]
        # Layer-1 input exactly as GnnTNet.temporal adds it (same order of the additions).
        z = h
        if self.pe_time is not None:
            z = z + self.pe_time[:, None, :]
        if self.pe_obj is not None:
            z = z + self.pe_obj[None]
        qkv = ring.window("qkv", slots)  # (m, C, 3d): W (h + PE_obj)
        if self.qkv_time is not None:
            qkv = qkv + self.qkv_time[:, None, :]
        bias = self.b_in
        if self.use_progress:
            g = sinusoid(prog * PROGRESS_SCALE, d)  # (1, d) PE_global(t / T_max)
            z = z + g
            bias = bias + F.linear(g[0], self.w_in)
        qkv = qkv + bias
        valid = ring.window("valid", slots).reshape(1, 1, 1, m * C)
        mask = None if bool(valid.all()) or not bool(valid.any()) else valid
        x = z.reshape(1, m * C, d)
        qkv = qkv.reshape(1, m * C, 3 * d)
        last = len(self.layers) - 1
        for k, layer in enumerate(self.layers):
            x = _layer(layer, x, qkv if k == 0 else None, mask, C if k == last else None)
        return x

    def __len__(self) -> int:
        return self.ring.t + 1


def _layer(
    layer: nn.TransformerEncoderLayer,
    x: torch.Tensor,
    qkv: torch.Tensor | None,
    mask: torch.Tensor | None,
    keep: int | None,
) -> torch.Tensor:
    """One post-norm encoder layer (eval: no dropout) on (1, N, d) tokens.

    ``qkv`` (1, N, 3d): the input projection, when already computed. ``keep``: return only the
    last ``keep`` tokens (their queries alone are computed). ``mask`` (1, 1, 1, N) bool, True
    where a key is attended to.
    """
    attn = layer.self_attn
    N, d = x.shape[1], x.shape[2]
    H = attn.num_heads
    w, b = attn.in_proj_weight, attn.in_proj_bias
    if qkv is None:
        if keep is None:
            qkv = F.linear(x, w, b)
        else:  # keys and values of all tokens, queries of the kept ones only
            kv = F.linear(x, w[d:], b[d:])
            q = F.linear(x[:, -keep:], w[:d], b[:d])
    if qkv is not None:
        q, kv = qkv[..., :d], qkv[..., d:]
        if keep is not None:
            q = q[:, -keep:]
    k, v = kv[..., :d], kv[..., d:]
    nq = q.shape[1]
    heads = (q.reshape(1, nq, H, -1), k.reshape(1, N, H, -1), v.reshape(1, N, H, -1))
    q_, k_, v_ = (t.transpose(1, 2) for t in heads)
    o = F.scaled_dot_product_attention(q_, k_, v_, attn_mask=mask)  # (1, H, nq, d / H)
    o = F.linear(o.transpose(1, 2).reshape(1, nq, d), attn.out_proj.weight, attn.out_proj.bias)
    res = x if keep is None else x[:, -keep:]
    y = layer.norm1(res + o)
    f = layer.linear2(F.relu(layer.linear1(y)))
    return layer.norm2(y + f)
