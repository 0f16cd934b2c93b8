"""GnnT's Transformer encoder, run layer by layer as functions (paper B.2; issue #21, item 2).

Only the last C tokens leave the encoder (the current frame's: B.2 feeds the head the last C
elements of ``S_out``), and on the CPU PyTorch's fused attention is slow at GnnT's head width
(d_h / heads = 16), above all to differentiate. Every batch pass of ``GnnTNet.temporal``
(training, the held-out loss, ``score``) therefore runs the encoder's own layers and
parameters as functions, with two changes that leave outputs and gradients the same up to
float reassociation:

* **the last layer keeps only the last C tokens.** It computes the keys and values of all
  m·C tokens, but the queries, the output projection, the feed-forward block and the norms
  only for the C tokens that leave the encoder. The other outputs of that layer are discarded
  by :class:`torch.nn.TransformerEncoder`'s caller anyway, so in training their gradients are
  zero (the incremental stream, :mod:`watchdog.detectors.gnnt.stream`, makes the same cut);
* **on the CPU, attention is two batched matmuls and a softmax** instead of
  :func:`torch.nn.functional.scaled_dot_product_attention` (other devices keep the fused
  kernels). In a ``cpu``-preset training batch
  (B = 256, 100 tokens, 2 heads of 16) the CPU flash kernel and its backward took 34 ms of
  205 ms, against 29 ms for the explicit form. Attention dropout applies to the softmax
  weights, as in ``nn.MultiheadAttention``; in evaluation mode every dropout is off.

``scripts/bench_training.py`` and ``scripts/bench_gnnt.py`` measure the effect
(``docs/performance.md``); ``tests/test_gnnt.py`` checks tokens and parameter gradients against
the module in training mode, with and without missing entities.

Shapes::

    x     (B, N, d)   tokens, N = m·C
    pad   (B, N)      bool, True where a key is not attended to (or None)
    out   (B, keep, d)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def supports_layerwise(encoder: nn.TransformerEncoder) -> bool:
    """True when :func:`encode_last` reproduces ``encoder``: post-norm ReLU layers with packed
    input projections, biases, no extra key/value biases and no final norm (PyTorch's
    defaults, which ``GnnTNet`` builds)."""
    for layer in encoder.layers:
        attn = layer.self_attn
        if (
            layer.norm_first
            or layer.activation_relu_or_gelu != 1  # 1 = ReLU
            or not attn._qkv_same_embed_dim
            or attn.in_proj_bias is None
            or attn.bias_k is not None
            or attn.add_zero_attn
            or not attn.batch_first
        ):
            return False
    return encoder.norm is None


def encode_last(
    encoder: nn.TransformerEncoder,
    x: torch.Tensor,
    pad: torch.Tensor | None,
    keep: int,
    explicit: bool | None = None,
) -> torch.Tensor:
    """``encoder(x, src_key_padding_mask=pad)[:, -keep:]``, in the encoder's mode (dropout in
    training, none in evaluation).

    Args:
        encoder: A batch-first encoder for which :func:`supports_layerwise` holds.
        x: (B, N, d) input tokens.
        pad: (B, N) True where a key is ignored; no row may be all True.
        keep: How many trailing tokens to return (C).
        explicit: Attention as matmuls and a softmax (True) or through
            ``scaled_dot_product_attention`` (False). None: explicit on the CPU, where it is
            faster at head width 16; the fused kernels elsewhere (CUDA's flash and
            memory-efficient kernels do not store the (B, H, n, N) weights).

    Returns:
        (B, keep, d) the last ``keep`` output tokens.
    """
    B, N = x.shape[:2]
    bias = None
    if pad is not None:  # additive key mask, as nn.MultiheadAttention builds it from pad
        bias = torch.zeros(B, 1, 1, N, dtype=x.dtype, device=x.device)
        bias.masked_fill_(pad[:, None, None, :], float("-inf"))
    if explicit is None:
        explicit = x.device.type == "cpu"
    layers = list(encoder.layers)
    for k, layer in enumerate(layers):
        x = _layer(layer, x, bias, keep if k == len(layers) - 1 else None, explicit)
    return x


def _layer(
    layer: nn.TransformerEncoderLayer,
    x: torch.Tensor,
    bias: torch.Tensor | None,
    keep: int | None,
    explicit: bool,
) -> torch.Tensor:
    """One post-norm layer: (B, N, d) -> (B, N, d), or (B, keep, d) with ``keep``."""
    attn = layer.self_attn
    B, N, d = x.shape
    H = attn.num_heads
    dh = d // H
    w, b = attn.in_proj_weight, attn.in_proj_bias
    assert b is not None
    if keep is None:
        res = x
        q, k, v = F.linear(x, w, b).view(B, N, 3, H, dh).permute(2, 0, 3, 1, 4)  # (B, H, N, dh)
    else:  # keys and values of every token, queries of the kept ones only
        res = x[:, -keep:]
        q = F.linear(res, w[:d], b[:d]).view(B, keep, H, dh).transpose(1, 2)
        k, v = F.linear(x, w[d:], b[d:]).view(B, N, 2, H, dh).permute(2, 0, 3, 1, 4)
    p = attn.dropout if layer.training else 0.0
    if explicit:
        s = torch.matmul(q * dh**-0.5, k.transpose(-1, -2))  # (B, H, n, N)
        if bias is not None:
            s = s + bias
        o = torch.matmul(F.dropout(torch.softmax(s, dim=-1), p, p > 0), v)
    else:
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=bias, dropout_p=p)
    o = o.transpose(1, 2).reshape(B, res.shape[1], d)  # (B, n, d)
    o = attn.out_proj(o)
    y = layer.norm1(res + layer.dropout1(o))
    f = layer.linear2(layer.dropout(F.relu(layer.linear1(y))))
    return layer.norm2(y + layer.dropout2(f))
