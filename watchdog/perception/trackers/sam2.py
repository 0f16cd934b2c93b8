"""SAM2 video tracking (paper B.1, Stage 2) with the ``sam2`` package's video predictor.

The predictor is built from a config and a checkpoint the user gives; nothing is downloaded.
Frames are handed to the predictor from memory (resized to the model's ``image_size`` and
normalised as sam2's own loader does), the initial boxes prompt frame 0, and each propagated
mask gives its entity's centroid; degenerate (empty) masks follow the shared B.1 rule.

Install (CPU, no torchvision needed for the video predictor)::

    SAM2_BUILD_CUDA=0 pip install --no-build-isolation --no-deps sam2
    pip install hydra-core iopath pillow tqdm
"""

from __future__ import annotations

import contextlib
import os
import pickle
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np

from watchdog.core.errors import ConfigError, NotAvailableError
from watchdog.perception.tracks import Tracks, check_boxes, check_frames, finalize, mask_centroids

CONFIGS = {
    "tiny": "configs/sam2.1/sam2.1_hiera_t.yaml",
    "small": "configs/sam2.1/sam2.1_hiera_s.yaml",
    "base_plus": "configs/sam2.1/sam2.1_hiera_b+.yaml",
    "large": "configs/sam2.1/sam2.1_hiera_l.yaml",
}
_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


def _require_sam2() -> Any:
    try:
        import sam2.build_sam as build_sam
    except ImportError as exc:
        raise NotAvailableError(
            f"sam2 tracker needs the sam2 package ({exc}); install it with "
            "SAM2_BUILD_CUDA=0 pip install --no-build-isolation --no-deps sam2 && "
            "pip install hydra-core iopath"
        ) from None
    return build_sam


@contextlib.contextmanager
def _config_dir(config: Path) -> Iterator[str]:
    """Point hydra at a local config file's directory, restoring sam2's package config after."""
    from hydra import initialize_config_dir, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(config.parent.resolve()), version_base="1.2"):
            yield config.name
    finally:
        GlobalHydra.instance().clear()
        initialize_config_module("sam2", version_base="1.2")


def build_predictor(
    config: str,
    checkpoint: str | os.PathLike[str] | None,
    *,
    device: str = "cpu",
    image_size: int | None = None,
) -> Any:
    """A ``SAM2VideoPredictor`` (random weights when ``checkpoint`` is None).

    Args:
        config: ``tiny``/``small``/``base_plus``/``large``, a sam2 package config name such as
            ``configs/sam2.1/sam2.1_hiera_t.yaml``, or a local YAML file.
        checkpoint: Local ``.pt`` checkpoint matching ``config``; None = random weights (tests).
        device: torch device.
        image_size: Override the model input size (multiple of 16; real checkpoints are
            trained at 1024).
    """
    build_sam = _require_sam2()
    if checkpoint is not None and not Path(checkpoint).is_file():
        raise NotAvailableError(f"sam2: checkpoint {str(checkpoint)!r} does not exist")
    if image_size is not None and (int(image_size) < 64 or int(image_size) % 16):
        raise ConfigError(f"sam2: image_size must be a multiple of 16 and >= 64, got {image_size}")
    overrides = [] if image_size is None else [f"++model.image_size={int(image_size)}"]
    name = CONFIGS.get(config, config)
    local = Path(name)
    ckpt = None if checkpoint is None else str(checkpoint)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*cannot import name '_C'.*")
        try:
            if local.suffix in (".yaml", ".yml") and local.is_file():
                with _config_dir(local) as cfg_name:
                    return build_sam.build_sam2_video_predictor(
                        cfg_name, ckpt, device=device, hydra_overrides_extra=overrides
                    )
            return build_sam.build_sam2_video_predictor(
                name, ckpt, device=device, hydra_overrides_extra=overrides
            )
        except (KeyError, RuntimeError, EOFError, pickle.UnpicklingError) as exc:
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise ConfigError(
                f"sam2: cannot build {name!r} with checkpoint {ckpt!r} ({first[:160]})"
            ) from None
        except Exception as exc:  # hydra MissingConfigException and friends
            if type(exc).__name__ in ("MissingConfigException", "ConfigCompositionException"):
                raise ConfigError(
                    f"sam2: unknown config {config!r}; use one of {', '.join(CONFIGS)}, a sam2 "
                    "package config name or a local YAML file"
                ) from None
            raise


class SAM2Tracker:
    """Mask-centroid tracks from SAM2's video predictor.

    Args:
        checkpoint: Local SAM2 checkpoint (``sam2.1_hiera_tiny.pt`` ...). None needs
            ``random_weights=True`` (tests and timing only: the masks are meaningless).
        config: Model config (see :func:`build_predictor`); must match the checkpoint.
        device: torch device (``cpu``, ``cuda``).
        image_size: Model input size override (default: the config's, 1024).
        min_pixels: Smaller masks are degenerate.
        mask_threshold: Logit above which a pixel is in the mask.
        interpolate: Offline, non-causal B.1 interpolation over gaps, for plots only (default
            False: the causal fill rule of :func:`~watchdog.core.episode.forward_fill`).
        random_weights: Allow ``checkpoint=None``.
        predictor: An already-built predictor (overrides the other build arguments).
    """

    name = "sam2"

    def __init__(
        self,
        checkpoint: str | os.PathLike[str] | None = None,
        config: str = "tiny",
        *,
        device: str = "cpu",
        image_size: int | None = None,
        min_pixels: int = 4,
        mask_threshold: float = 0.0,
        interpolate: bool = False,
        random_weights: bool = False,
        predictor: Any = None,
    ) -> None:
        if predictor is None:
            if checkpoint is None and not random_weights:
                raise ConfigError(
                    "sam2: give a checkpoint (see docs/perception.md); random_weights=True "
                    "builds an untrained model for tests"
                )
            predictor = build_predictor(config, checkpoint, device=device, image_size=image_size)
        self.predictor = predictor
        self.config = config
        self.checkpoint = None if checkpoint is None else str(checkpoint)
        self.device = device
        self.min_pixels = int(min_pixels)
        self.mask_threshold = float(mask_threshold)
        self.interpolate = bool(interpolate)

    def _images(self, frames: np.ndarray) -> Any:
        """(T, 3, S, S) float32 normalised model inputs."""
        import torch
        import torch.nn.functional as F

        S = int(self.predictor.image_size)
        mean = torch.tensor(_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(_STD).view(1, 3, 1, 1)
        out = torch.empty((frames.shape[0], 3, S, S), dtype=torch.float32)
        for i in range(0, frames.shape[0], 32):
            x = torch.from_numpy(np.ascontiguousarray(frames[i : i + 32])).permute(0, 3, 1, 2)
            x = F.interpolate(x.float() / 255.0, size=(S, S), mode="bilinear", antialias=True)
            out[i : i + 32] = (x - mean) / std
        return out

    def track(
        self, frames: np.ndarray, boxes: np.ndarray, present: np.ndarray | None = None
    ) -> Tracks:
        import sam2.sam2_video_predictor as svp
        import torch

        frames = check_frames(frames)
        T, H, W = frames.shape[:3]
        b, p = check_boxes(boxes, (H, W), present)
        C = b.shape[0]
        raw = np.full((T, C, 2), np.nan)
        out_boxes = np.full((T, C, 4), np.nan)
        valid = np.zeros((T, C), bool)
        images = self._images(frames)
        pred = self.predictor
        ids = [int(c) for c in np.flatnonzero(p)]
        t0, c0 = time.perf_counter(), time.process_time()
        with (
            warnings.catch_warnings(),
            mock.patch.object(svp, "load_video_frames", lambda **kw: (images, H, W)),
            mock.patch.object(svp, "tqdm", lambda it, *a, **kw: it),
            torch.inference_mode(),
        ):
            warnings.filterwarnings("ignore", message=".*cannot import name '_C'.*")
            warnings.filterwarnings("ignore", message=".*post-processing.*")
            state = pred.init_state(video_path="<frames>", offload_video_to_cpu=True)
            for c in ids:
                pred.add_new_points_or_box(
                    state, frame_idx=0, obj_id=c, box=b[c].astype(np.float32)
                )
            if ids:
                for t, obj_ids, masks in pred.propagate_in_video(state):
                    m = (masks[:, 0] > self.mask_threshold).cpu().numpy()  # (n, H, W)
                    cent, _, bx = mask_centroids(m, self.min_pixels)
                    cols = [int(o) for o in obj_ids]
                    raw[t, cols], out_boxes[t, cols] = cent, bx
            pred.reset_state(state)
        spf = (time.perf_counter() - t0) / T
        cpu = (time.process_time() - c0) / T
        valid = np.isfinite(raw).all(-1) & p[None]
        return finalize(
            raw,
            valid,
            backend=self.name,
            seconds_per_frame=spf,
            boxes=out_boxes,
            interpolate=self.interpolate,
            info={
                "config": self.config,
                "checkpoint": self.checkpoint,
                "image_size": int(pred.image_size),
                "device": self.device,
                "cpu_seconds_per_frame": cpu,
            },
        )
