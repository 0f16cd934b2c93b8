"""Per-patch image features for the visual baseline (:mod:`watchdog.detectors.fidel`), behind one protocol.

A :class:`FeatureExtractor` maps RGB frames to one feature vector per patch of a fixed
``grid = (gh, gw)``, patches in row-major order (patch ``i`` covers grid row ``i // gw``, column
``i % gw``)::

    frames (N, H, W, 3) uint8 RGB  ->  features (N, gh * gw, D) float32

Two extractors:

* :class:`HistHogExtractor` (``"hist-hog"``, the default; no weights): each frame is resized to
  ``image_size``² (``cv2.INTER_AREA``), cut into ``grid``² patches, and each patch described by a
  joint RGB colour histogram (Hellinger-embedded: the square root of the normalised histogram, so
  unit L2 norm) and a HOG block (unsigned gradient orientations from OpenCV's ``[-1, 0, 1]``
  Sobel, linearly interpolated votes, ``hog_cells``² cells per patch, L2-Hys normalised with a
  floor, Dalal & Triggs). The two parts are weighted ``sqrt(1 - hog_weight)`` and
  ``sqrt(hog_weight)``, so a patch vector has L2 norm at most 1. (This OpenCV build has no
  ``cv2.HOGDescriptor``; the block is computed here from ``cv2.Sobel`` / ``cv2.cartToPolar``.)
* :class:`Dinov2Extractor` (``"dinov2"``): a pretrained encoder loaded through
  ``transformers.AutoModel`` from a *local* directory (no download). Preprocessing is done here
  with OpenCV and NumPy (no torchvision, no image-processor class): resize of the whole frame to
  ``image_size``² (bicubic, no crop), scale to [0, 1], normalise with the ``image_mean`` /
  ``image_std`` of the directory's ``preprocessor_config.json`` (ImageNet's when absent). The
  patch tokens of ``last_hidden_state`` (CLS and register tokens dropped) are average-pooled to
  ``grid`` and L2-normalised.

:func:`make_extractor` builds one from a name and JSON-able options (what the detector stores).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from watchdog.core.errors import ConfigError, DatasetError, NotAvailableError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@runtime_checkable
class FeatureExtractor(Protocol):
    """Frames -> per-patch features on a fixed patch grid."""

    @property
    def grid(self) -> tuple[int, int]:
        """(gh, gw) patches per frame."""
        ...

    def describe(self) -> dict[str, Any]:
        """JSON-able identity (name and every option that changes the features)."""
        ...

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 RGB -> (N, gh * gw, D) float32, deterministic per frame."""
        ...


def patch_centres(grid: tuple[int, int]) -> np.ndarray:
    """(gh * gw, 2) patch centres as (x, y) in [0, 1] image units, row-major."""
    gh, gw = grid
    ys, xs = np.meshgrid((np.arange(gh) + 0.5) / gh, (np.arange(gw) + 0.5) / gw, indexing="ij")
    return np.stack([xs.ravel(), ys.ravel()], 1)


def _check_frames(frames: np.ndarray) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim == 3:
        frames = frames[None]
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ConfigError(
            f"features: frames must be (N, H, W, 3) uint8 RGB, got {frames.shape} {frames.dtype}"
        )
    return frames


# ----------------------------------------------------------------------------- hist + HOG
class HistHogExtractor:
    """Colour histogram + HOG per patch, OpenCV and NumPy only (no weights).

    Args:
        image_size: Side of the square the frame is resized to, pixels; must be a multiple of
            ``grid * hog_cells``.
        grid: Patches per side (``grid``² patches of ``image_size / grid`` pixels).
        colour_bins: Bins per RGB channel of the joint colour histogram (``colour_bins``³ bins).
        hog_bins: Unsigned orientation bins over [0°, 180°).
        hog_cells: HOG cells per patch side (one normalisation block per patch).
        hog_weight: Share of the squared norm given to the HOG part, in [0, 1].
        hog_eps: Normalisation floor as a mean gradient magnitude per pixel (intensities in
            [0, 1]): blocks much weaker than this (flat table, compression noise) stay near 0
            instead of being blown up to unit norm.

    Feature size ``D = colour_bins³ + hog_cells² · hog_bins`` (64 + 36 = 100 at the defaults).
    """

    name = "hist-hog"

    def __init__(
        self,
        image_size: int = 128,
        grid: int = 8,
        colour_bins: int = 4,
        hog_bins: int = 9,
        hog_cells: int = 2,
        hog_weight: float = 0.5,
        hog_eps: float = 0.01,
    ) -> None:
        if grid < 1 or hog_cells < 1 or image_size % (grid * hog_cells):
            raise ConfigError(
                f"hist-hog: image_size {image_size} must be a positive multiple of "
                f"grid * hog_cells = {grid} * {hog_cells}"
            )
        if not 1 <= colour_bins <= 16 or hog_bins < 1:
            raise ConfigError(
                f"hist-hog: colour_bins must be in 1..16 and hog_bins >= 1, got "
                f"{colour_bins}, {hog_bins}"
            )
        if not 0.0 <= hog_weight <= 1.0 or hog_eps <= 0:
            raise ConfigError(
                f"hist-hog: hog_weight must be in [0, 1] and hog_eps > 0, got {hog_weight}, {hog_eps}"
            )
        self.image_size = int(image_size)
        self._grid = int(grid)
        self.colour_bins = int(colour_bins)
        self.hog_bins = int(hog_bins)
        self.hog_cells = int(hog_cells)
        self.hog_weight = float(hog_weight)
        self.hog_eps = float(hog_eps)

    @property
    def grid(self) -> tuple[int, int]:
        return (self._grid, self._grid)

    @property
    def dim(self) -> int:
        return self.colour_bins**3 + self.hog_cells**2 * self.hog_bins

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "image_size": self.image_size,
            "grid": self._grid,
            "colour_bins": self.colour_bins,
            "hog_bins": self.hog_bins,
            "hog_cells": self.hog_cells,
            "hog_weight": self.hog_weight,
            "hog_eps": self.hog_eps,
        }

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        frames = _check_frames(frames)
        return np.stack([self._one(f) for f in frames]) if len(frames) else self._empty()

    def _empty(self) -> np.ndarray:
        return np.zeros((0, self._grid**2, self.dim), np.float32)

    def _one(self, frame: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 -> (P, D) float32."""
        import cv2

        S, g, c = self.image_size, self._grid, self.hog_cells
        img = cv2.resize(frame, (S, S), interpolation=cv2.INTER_AREA)  # (S, S, 3) uint8
        ps = S // g  # patch side, pixels
        # patch index of every pixel, row-major over the grid
        pid = (np.arange(S)[:, None] // ps) * g + (np.arange(S)[None, :] // ps)  # (S, S)

        # colour: joint RGB histogram per patch, Hellinger embedding (unit L2 norm)
        nb = self.colour_bins
        q = (img.astype(np.int64) * nb) >> 8  # (S, S, 3) in 0..nb-1
        cid = (q[..., 0] * nb + q[..., 1]) * nb + q[..., 2]
        hist = np.bincount((pid * nb**3 + cid).ravel(), minlength=g * g * nb**3)
        colour = np.sqrt(hist.reshape(g * g, nb**3) / float(ps * ps))

        # HOG: unsigned orientations, linear votes between neighbouring bins, one block per patch
        gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
        gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=1)
        gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=1)
        mag, ang = cv2.cartToPolar(gx, gy, angleInDegrees=True)
        nbins = self.hog_bins
        pos = (np.mod(ang.astype(np.float64), 180.0) / (180.0 / nbins)) - 0.5
        lo = np.floor(pos)
        w_hi = pos - lo
        lo_i = np.mod(lo.astype(np.int64), nbins)
        hi_i = np.mod(lo_i + 1, nbins)
        cs = ps // c  # cell side, pixels
        cell = (np.arange(S)[:, None] // cs) * (g * c) + (np.arange(S)[None, :] // cs)
        n_cells = (g * c) ** 2
        m = mag.astype(np.float64)
        h = np.bincount((cell * nbins + lo_i).ravel(), (m * (1 - w_hi)).ravel(), n_cells * nbins)
        h += np.bincount((cell * nbins + hi_i).ravel(), (m * w_hi).ravel(), n_cells * nbins)
        h = h.reshape(g, c, g, c, nbins).transpose(0, 2, 1, 3, 4).reshape(g * g, c * c * nbins)
        eps = self.hog_eps * ps * ps
        h = h / np.sqrt((h**2).sum(1, keepdims=True) + eps**2)  # norm < 1, ~0 for weak blocks
        n1 = np.linalg.norm(h, axis=1, keepdims=True)
        h = np.minimum(h, 0.2)  # L2-Hys: clip, then restore the pre-clip norm
        h = h * (n1 / np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12))

        out = np.concatenate(
            [np.sqrt(1.0 - self.hog_weight) * colour, np.sqrt(self.hog_weight) * h], 1
        )
        return out.astype(np.float32)


# ----------------------------------------------------------------------------- DINOv2
class Dinov2Extractor:
    """Patch tokens of a local DINOv2 (or any ViT ``AutoModel``) checkpoint, pooled to a grid.

    Args:
        model_path: Directory with ``config.json`` and weights (``save_pretrained`` layout);
            loaded with ``local_files_only=True``, never downloaded.
        image_size: Side of the square input, pixels (the model's positional embeddings are
            interpolated; ``image_size // patch_size`` tokens per side).
        grid: Output patches per side (tokens are average-pooled to ``grid``²).
        device: Torch device string.
        batch_size: Frames per forward pass; the last batch is zero-padded to this size so a
            frame's features do not depend on how many frames came with it.

    Feature size ``D`` = the model's ``hidden_size``.
    """

    name = "dinov2"

    def __init__(
        self,
        model_path: str,
        image_size: int = 224,
        grid: int = 8,
        device: str = "cpu",
        batch_size: int = 8,
    ) -> None:
        if grid < 1 or image_size < 1 or batch_size < 1:
            raise ConfigError(
                f"dinov2: grid, image_size and batch_size must be >= 1, got "
                f"{grid}, {image_size}, {batch_size}"
            )
        path = Path(model_path)
        if not (path / "config.json").is_file():
            raise DatasetError(f"{path}: not a local model directory (no config.json)")
        try:
            import torch
            from transformers import AutoModel
        except ImportError as exc:
            raise NotAvailableError(
                f"dinov2 features need torch and transformers ({exc})"
            ) from None
        self.model_path = str(model_path)
        self.image_size = int(image_size)
        self._grid = int(grid)
        self.device = str(device)
        self.batch_size = int(batch_size)
        self._torch = torch
        self._model = AutoModel.from_pretrained(str(path), local_files_only=True).to(self.device)
        self._model.eval()
        cfg = self._model.config
        self.patch_size = int(getattr(cfg, "patch_size", 14))
        self.n_skip = 1 + int(getattr(cfg, "num_register_tokens", 0) or 0)  # CLS + registers
        if self.image_size < self.patch_size:
            raise ConfigError(
                f"dinov2: image_size {self.image_size} is smaller than the patch size {self.patch_size}"
            )
        mean, std = IMAGENET_MEAN, IMAGENET_STD
        pre = path / "preprocessor_config.json"
        if pre.is_file():
            try:
                pc = json.loads(pre.read_text())
                mean = tuple(pc.get("image_mean", mean))
                std = tuple(pc.get("image_std", std))
            except (json.JSONDecodeError, TypeError):
                raise DatasetError(f"{pre}: invalid JSON") from None
        self.mean = np.asarray(mean, np.float32).reshape(1, 1, 3)
        self.std = np.asarray(std, np.float32).reshape(1, 1, 3)

    @property
    def grid(self) -> tuple[int, int]:
        return (self._grid, self._grid)

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "model_path": self.model_path,
            "image_size": self.image_size,
            "grid": self._grid,
            "mean": self.mean.ravel().tolist(),
            "std": self.std.ravel().tolist(),
        }

    def preprocess(self, frames: np.ndarray) -> np.ndarray:
        """(N, H, W, 3) uint8 -> (N, 3, S, S) float32 normalised pixel values."""
        import cv2

        S = self.image_size
        out = np.empty((len(frames), 3, S, S), np.float32)
        for i, f in enumerate(frames):
            x = cv2.resize(f, (S, S), interpolation=cv2.INTER_CUBIC).astype(np.float32) / 255.0
            out[i] = ((x - self.mean) / self.std).transpose(2, 0, 1)
        return out

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        frames = _check_frames(frames)
        torch = self._torch
        g, B = self._grid, self.batch_size
        chunks = []
        for s in range(0, len(frames), B):
            x = self.preprocess(frames[s : s + B])
            n = len(x)
            if n < B:
                x = np.concatenate([x, np.zeros((B - n, *x.shape[1:]), np.float32)])
            with torch.inference_mode():
                hs = self._model(pixel_values=torch.from_numpy(x).to(self.device)).last_hidden_state
                tok = hs[:, self.n_skip :]  # (B, side², D)
                side = math.isqrt(int(tok.shape[1]))
                if side * side != tok.shape[1]:
                    raise NotAvailableError(
                        f"dinov2: {tok.shape[1]} patch tokens do not form a square grid"
                    )
                fmap = tok.reshape(B, side, side, -1).permute(0, 3, 1, 2)
                pooled = torch.nn.functional.adaptive_avg_pool2d(fmap, (g, g))
                feats = pooled.permute(0, 2, 3, 1).reshape(B, g * g, -1)
                feats = torch.nn.functional.normalize(feats, dim=-1)
            chunks.append(feats[:n].float().cpu().numpy())
        if not chunks:
            return np.zeros((0, g * g, int(self._model.config.hidden_size)), np.float32)
        return np.concatenate(chunks).astype(np.float32)


# ----------------------------------------------------------------------------- factory
EXTRACTORS = ("hist-hog", "dinov2")


def make_extractor(name: str, **options: Any) -> FeatureExtractor:
    """An extractor by name; ``options`` are its constructor arguments (None = its default).

    Raises:
        ConfigError: unknown name or option.
    """
    opts = {k: v for k, v in options.items() if v is not None}
    cls: type[HistHogExtractor] | type[Dinov2Extractor]
    if name == "hist-hog":
        cls = HistHogExtractor
    elif name == "dinov2":
        cls = Dinov2Extractor
        if "model_path" not in opts:
            raise ConfigError("features 'dinov2' needs model_path (a local model directory)")
    else:
        raise ConfigError(f"unknown feature extractor {name!r}; known: {', '.join(EXTRACTORS)}")
    try:
        return cls(**opts)
    except TypeError as exc:
        raise ConfigError(f"features {name!r}: {exc}") from None
