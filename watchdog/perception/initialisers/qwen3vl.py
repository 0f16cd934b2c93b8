"""Qwen3-VL initialiser (paper B.1, Stage 1), Hugging Face transformers, offline only.

Model inputs are built without ``AutoProcessor`` (whose Qwen3-VL video processor needs
torchvision): the checkpoint's Qwen2 tokenizer, ``Qwen2VLImageProcessorPil`` and the Qwen chat
format written by hand, with each ``<|image_pad|>`` expanded to
``image_grid_thw.prod() // merge_size**2`` tokens.

Nothing is downloaded: ``model_path`` is a local checkpoint directory, or a repo id that is
already in the local Hugging Face cache (loaded with ``local_files_only=True``).

Sampling is seeded without touching the global RNG: each attempt runs inside
``torch.random.fork_rng()`` with ``torch.manual_seed(seed + k)``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.errors import ConfigError, NotAvailableError
from watchdog.perception.initialisers.base import Initialisation, check_frame
from watchdog.perception.initialisers.parse import ParseResult, parse_response
from watchdog.perception.initialisers.prompts import TaskPrompt, task_prompt

MAX_ATTEMPTS = 7


def temperature(k: int) -> float:
    """Attempt ``k``'s temperature (k = 1..7): T_k = 0.10 + (k - 1) * 0.15."""
    return round(0.10 + (k - 1) * 0.15, 10)


def chat_text(prompt: str, n_image_tokens: int) -> str:
    """One user turn with one image, then the assistant prefix (Qwen chat format)."""
    image = "<|vision_start|>" + "<|image_pad|>" * n_image_tokens + "<|vision_end|>"
    return f"<|im_start|>user\n{image}{prompt}<|im_end|>\n<|im_start|>assistant\n"


def _require_transformers() -> Any:
    try:
        import transformers
    except ImportError as exc:
        raise NotAvailableError(
            f"qwen3vl initialiser needs transformers and torch ({exc}); install the "
            "'perception' extra"
        ) from None
    return transformers


class Qwen3VLInitialiser:
    """Boxes from Qwen3-VL with the B.1 retry / temperature-annealing / validation loop.

    Args:
        model_path: Local checkpoint directory (or a repo id already in the local HF cache).
            Ignored when ``model`` is given.
        model, tokenizer, image_processor: Already-built components (tests, notebooks).
        device: torch device for the model.
        dtype: torch dtype name for loading (``"bfloat16"``, ``"float32"``, ``"auto"``).
        max_attempts: Queries before giving up (paper: 7).
        max_new_tokens: Generation budget per attempt.
        seed: Base seed; attempt k samples with seed + k.
        task_description: Overrides the prompt's default user task string.
        max_image_pixels: Cap on the resized image area given to the vision tower (None: the
            checkpoint's processor setting).
    """

    name = "qwen3vl"

    def __init__(
        self,
        model_path: str | os.PathLike[str] | None = None,
        *,
        model: Any = None,
        tokenizer: Any = None,
        image_processor: Any = None,
        device: str = "cpu",
        dtype: str = "auto",
        max_attempts: int = MAX_ATTEMPTS,
        max_new_tokens: int = 512,
        seed: int = 0,
        task_description: str | None = None,
        max_image_pixels: int | None = None,
    ) -> None:
        if not 1 <= int(max_attempts) <= 50:
            raise ConfigError(f"qwen3vl: max_attempts must be in 1..50, got {max_attempts}")
        if int(max_new_tokens) < 1:
            raise ConfigError(f"qwen3vl: max_new_tokens must be >= 1, got {max_new_tokens}")
        self.max_attempts = int(max_attempts)
        self.max_new_tokens = int(max_new_tokens)
        self.seed = int(seed)
        self.task_description = task_description
        self.device = device
        if model is None:
            if model_path is None:
                raise ConfigError("qwen3vl: give model_path (a local Qwen3-VL checkpoint)")
            model, tokenizer, image_processor = load_components(model_path, device, dtype)
        elif tokenizer is None or image_processor is None:
            raise ConfigError("qwen3vl: a prebuilt model needs its tokenizer and image_processor")
        self.model = model
        self.tokenizer = tokenizer
        self.image_processor = image_processor
        self.max_image_pixels = max_image_pixels
        self._check_token_ids()

    # ------------------------------------------------------------------ set-up
    def _check_token_ids(self) -> None:
        cfg = self.model.config
        tok = self.tokenizer
        for attr, token in (
            ("image_token_id", "<|image_pad|>"),
            ("vision_start_token_id", "<|vision_start|>"),
            ("vision_end_token_id", "<|vision_end|>"),
        ):
            want = getattr(cfg, attr, None)
            got = tok.convert_tokens_to_ids(token)
            if want is not None and want != got:
                raise ConfigError(
                    f"qwen3vl: tokenizer id of {token} is {got} but the model config's {attr} "
                    f"is {want}; tokenizer and model come from different checkpoints"
                )
        self.eos_token_id = tok.convert_tokens_to_ids("<|im_end|>")
        pad = tok.pad_token_id
        self.pad_token_id = pad if pad is not None else self.eos_token_id

    @staticmethod
    def temperatures(n: int = MAX_ATTEMPTS) -> list[float]:
        """The annealing schedule T_1..T_n."""
        return [temperature(k) for k in range(1, n + 1)]

    def model_inputs(self, frame: np.ndarray, prompt: str) -> dict[str, Any]:
        """Tokenised chat + pixel values for one frame ((H, W, 3) uint8)."""
        from PIL import Image

        kwargs: dict[str, Any] = {"return_tensors": "pt"}
        if self.max_image_pixels is not None:
            size = dict(getattr(self.image_processor, "size", {}) or {})
            size["longest_edge"] = int(self.max_image_pixels)
            size["shortest_edge"] = min(
                int(size.get("shortest_edge", 0)), int(self.max_image_pixels)
            )
            kwargs["size"] = size
        img = self.image_processor(images=[Image.fromarray(frame)], **kwargs)
        merge = int(getattr(self.image_processor, "merge_size", 2))
        n_tok = int(img["image_grid_thw"][0].prod()) // merge**2
        enc = self.tokenizer(chat_text(prompt, n_tok), return_tensors="pt")
        inputs = {
            "input_ids": enc["input_ids"],
            "attention_mask": enc["attention_mask"],
            "pixel_values": img["pixel_values"],
            "image_grid_thw": img["image_grid_thw"],
        }
        dev = getattr(self.model, "device", self.device)
        dtype = getattr(self.model, "dtype", None)
        out = {k: v.to(dev) for k, v in inputs.items()}
        if dtype is not None:
            out["pixel_values"] = out["pixel_values"].to(dtype)
        return out

    def generate(self, inputs: dict[str, Any], temperature: float, seed: int) -> str:
        """One sampled response (decoded text) at ``temperature`` with ``seed``."""
        import torch

        with torch.random.fork_rng(devices=[]), torch.inference_mode():
            torch.manual_seed(seed)
            out = self.model.generate(
                **inputs,
                max_new_tokens=self.max_new_tokens,
                do_sample=True,
                temperature=float(temperature),
                top_p=1.0,
                top_k=0,
                eos_token_id=self.eos_token_id,
                pad_token_id=self.pad_token_id,
            )
        new = out[0, inputs["input_ids"].shape[1] :]
        return str(self.tokenizer.decode(new, skip_special_tokens=True))

    # ------------------------------------------------------------------ the B.1 loop
    def initialise(
        self, frame: np.ndarray, task: str, entity_names: Sequence[str] | None = None
    ) -> Initialisation:
        """Query up to ``max_attempts`` times; accept the first fully valid response.

        If none is fully valid, the attempt with the most valid objects (earliest on ties)
        gives the boxes it has and the other entities are flagged missing (``found`` False).
        """
        frame = check_frame(frame)
        prompt = task_prompt(task)
        names = _entity_order(prompt, entity_names)
        inputs = self.model_inputs(frame, prompt.render(self.task_description))
        attempts: list[dict[str, Any]] = []
        best: ParseResult | None = None
        for k in range(1, self.max_attempts + 1):
            T = temperature(k)
            text = self.generate(inputs, T, self.seed + k)
            res = parse_response(text, prompt)
            attempts.append(
                {"k": k, "temperature": T, "response": text[:2000], "verdict": res.summary()}
            )
            if best is None or res.n_valid > best.n_valid:
                best = res
            if res.ok:
                break
        assert best is not None
        return _to_initialisation(best, prompt, names, frame.shape[:2], attempts, self.name)


def _entity_order(prompt: TaskPrompt, entity_names: Sequence[str] | None) -> tuple[str, ...]:
    if entity_names is None:
        return prompt.entity_names
    names = tuple(entity_names)
    if sorted(names) != sorted(prompt.entity_names):
        raise ConfigError(
            f"task {prompt.task!r}: entities {list(names)} differ from the prompt's "
            f"{list(prompt.entity_names)}"
        )
    return names


def _to_initialisation(
    res: ParseResult,
    prompt: TaskPrompt,
    names: tuple[str, ...],
    image_size: tuple[int, int],
    attempts: list[dict[str, Any]],
    backend: str,
) -> Initialisation:
    pos = {o.entity: i for i, o in enumerate(prompt.objects)}
    C = len(names)
    boxes = np.full((C, 4), np.nan)
    found = np.zeros(C, bool)
    fine, coarse = [""] * C, [""] * C
    H, W = int(image_size[0]), int(image_size[1])
    for c, name in enumerate(names):
        o = res.objects[pos[name]]
        if o is None:
            continue
        b = o.pixel_box((H, W))
        if b[2] - b[0] <= 0 or b[3] - b[1] <= 0:
            continue
        boxes[c], found[c] = b, True
        fine[c], coarse[c] = o.fine_label, o.coarse_label
    return Initialisation(
        entity_names=names,
        boxes=boxes,
        found=found,
        fine_labels=tuple(fine),
        coarse_labels=tuple(coarse),
        image_size=(H, W),
        backend=backend,
        attempts=len(attempts),
        info={"accepted": res.ok, "attempts": attempts, "prompt_task": prompt.task},
    )


def load_components(
    model_path: str | os.PathLike[str], device: str = "cpu", dtype: str = "auto"
) -> tuple[Any, Any, Any]:
    """Model, tokenizer and PIL image processor from a local checkpoint, offline.

    Raises:
        NotAvailableError: transformers missing, or ``model_path`` is neither a directory
            nor a repo id in the local Hugging Face cache.
    """
    transformers = _require_transformers()
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import (
        Qwen2VLImageProcessorPil,
    )

    path = Path(model_path).expanduser()
    src: str = str(path) if path.exists() else str(model_path)
    if path.exists() and not (path / "config.json").is_file():
        raise NotAvailableError(f"qwen3vl: {path} has no config.json; not a checkpoint directory")
    try:
        import torch

        torch_dtype: Any = dtype if dtype == "auto" else getattr(torch, dtype)
        model = transformers.Qwen3VLForConditionalGeneration.from_pretrained(
            src, local_files_only=True, dtype=torch_dtype
        )
        tokenizer = transformers.AutoTokenizer.from_pretrained(src, local_files_only=True)
        processor = Qwen2VLImageProcessorPil.from_pretrained(src, local_files_only=True)
    except OSError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise NotAvailableError(
            f"qwen3vl: cannot load {model_path!r} offline ({first[:160]}); give a local "
            "checkpoint directory (see docs/perception.md)"
        ) from None
    except AttributeError:
        raise ConfigError(f"qwen3vl: unknown torch dtype {dtype!r}") from None
    model.to(device).eval()
    return model, tokenizer, processor
