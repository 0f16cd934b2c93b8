"""Tiny random-weight models for offline tests and timing (no download, no real checkpoint).

* :func:`tiny_qwen3vl`: a ~0.5 M-parameter ``Qwen3VLForConditionalGeneration`` with a byte-level
  ``Qwen2Tokenizer`` (256 byte tokens, no merges, the Qwen special tokens) and a
  ``Qwen2VLImageProcessorPil``; its output is junk, which is what the retry logic is tested on.
* :func:`tiny_sam2`: the sam2.1 hiera-tiny video predictor with random weights at a small
  ``image_size``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from watchdog.perception.trackers.sam2 import build_predictor

SPECIAL_TOKENS = (
    "<|im_end|>",
    "<|endoftext|>",
    "<|im_start|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|image_pad|>",
    "<|video_pad|>",
)


def _bytes_to_unicode() -> dict[int, str]:
    """GPT-2's reversible byte -> printable character map."""
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1))
    bs += list(range(ord("®"), ord("ÿ") + 1))
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return dict(zip(bs, map(chr, cs), strict=True))


def byte_tokenizer() -> Any:
    """A ``Qwen2Tokenizer`` over the 256 bytes plus the Qwen special tokens (ids 256..262)."""
    from transformers import Qwen2Tokenizer

    vocab = {ch: i for i, ch in enumerate(_bytes_to_unicode().values())}
    tok = Qwen2Tokenizer(
        vocab=vocab,
        merges=[],
        unk_token="<|endoftext|>",
        bos_token=None,
        eos_token="<|im_end|>",
        pad_token="<|endoftext|>",
    )
    tok.add_special_tokens({"additional_special_tokens": list(SPECIAL_TOKENS)})
    return tok


def tiny_qwen3vl(
    seed: int = 0, save_to: str | os.PathLike[str] | None = None
) -> tuple[Any, Any, Any]:
    """(model, tokenizer, image_processor) of a tiny random Qwen3-VL; optionally saved to a dir.

    Text: hidden 64, 2 layers, 4 heads / 2 KV heads, head_dim 16, interleaved M-RoPE [4, 2, 2].
    Vision: depth 2, hidden 64, patch 16, spatial merge 2, temporal patch 2, deepstack [0, 1].
    """
    import torch
    from transformers import Qwen3VLConfig, Qwen3VLForConditionalGeneration
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import (
        Qwen2VLImageProcessorPil,
    )

    tok = byte_tokenizer()
    ids = {t: tok.convert_tokens_to_ids(t) for t in SPECIAL_TOKENS}
    cfg = Qwen3VLConfig(
        text_config={
            "vocab_size": len(tok),
            "hidden_size": 64,
            "intermediate_size": 128,
            "num_hidden_layers": 2,
            "num_attention_heads": 4,
            "num_key_value_heads": 2,
            "head_dim": 16,
            "max_position_embeddings": 4096,
            "rope_parameters": {
                "rope_type": "default",
                "rope_theta": 5e6,
                "mrope_section": [4, 2, 2],
                "mrope_interleaved": True,
            },
        },
        vision_config={
            "depth": 2,
            "hidden_size": 64,
            "intermediate_size": 128,
            "num_heads": 4,
            "out_hidden_size": 64,
            "patch_size": 16,
            "spatial_merge_size": 2,
            "temporal_patch_size": 2,
            "num_position_embeddings": 256,
            "deepstack_visual_indexes": [0, 1],
        },
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = Qwen3VLForConditionalGeneration(cfg).eval()
    proc = Qwen2VLImageProcessorPil(
        patch_size=16,
        merge_size=2,
        temporal_patch_size=2,
        size={"shortest_edge": 32 * 32, "longest_edge": 128 * 128},
    )
    if save_to is not None:
        out = Path(save_to)
        out.mkdir(parents=True, exist_ok=True)
        model.save_pretrained(out)
        tok.save_pretrained(out)
        proc.save_pretrained(out)
    return model, tok, proc


def tiny_sam2(image_size: int = 128, device: str = "cpu") -> Any:
    """A random-weight sam2.1 hiera-tiny video predictor at ``image_size``."""
    return build_predictor("tiny", None, device=device, image_size=image_size)
