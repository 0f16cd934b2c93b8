"""Learned one-class baselines on flattened observation windows (paper §4.2, Table 8, C.2).

All three are trained on nominal windows only and score step t from the window of the m steps
ending at t (warm-up: frame 0 repeated), as FAIL-Detect [10] and the AE-Recon baseline [41] do
with observation features. The window feature ``O`` is the flattened (m, C, 2) image-normalised
positions, standardised per dimension with the training mean and std over the valid entries
(std floored at ``std_floor``), set to 0 (the training mean) where the entity is unobserved,
followed by the (m, C) validity flags. Departure from the paper (C.2, B.1): the paper's features
are the B.1-filled positions, whose gap values use later frames; here validity is an explicit
input, so a causal placeholder (:func:`~watchdog.core.episode.forward_fill`) never reads as an
observation and a score never depends on a position at an invalid step.

* ``ae-recon``: an MLP autoencoder ``D -> latent -> D``; score = mean squared reconstruction
  error over the valid entries of the window.
* ``logpzo``: flow matching from data (τ = 0) to N(0, I) noise (τ = 1) on the path
  ``x_τ = (1 − τ) O + τ z``, target velocity ``z − O``. One Euler step takes O to its noise
  ``Z_O = O + v(O, 0)``; score = ``‖O + v(O, 0)‖²`` (FAIL-Detect logpZO).
* ``lopo``: the same flow-matching model; score = −log p(O) by integrating the probability-flow
  ODE from τ = 0 to 1 with ``ode_steps`` Euler steps and Hutchinson's trace estimator for the
  divergence, ``−log p(O) = ½‖x_1‖² + D/2 log 2π − ∫ div v dτ`` (FAIL-Detect lopO). The
  Rademacher probe vectors are drawn once from the seed at fit time and saved with the
  weights, so scoring is deterministic.

Attribution (issue #22, ``entity_scores``): both scores below that are sums over feature
dimensions split by the entity each dimension belongs to (the window's features are laid out
(m, C, 2) then (m, C)):

* ``ae-recon``: entity c's masked squared reconstruction error summed over its observed window
  positions, divided by the window's total count of observed entries, so the rows sum to the
  score; an entity unobserved over the whole window gets 0;
* ``logpzo``: entity c's part of ``‖O + v(O, 0)‖²``, over its position and validity dimensions
  (rows sum to the score). The velocity field couples the dimensions, as the autoencoder does;
  the split says where the one-step noise estimate is far from N(0, I);
* ``lopo`` does not attribute: −log p(O) is a joint density whose divergence integral (a
  Hutchinson trace estimate along the ODE path) has no per-entity decomposition, so
  ``entity_scores`` raises :class:`~watchdog.core.errors.NotAvailableError` instead of faking one.

Shapes::

    windows  (B, m, C, 2), valid (B, m, C) -> O (B, D), D = 3 m C
    score    (T,); entity_scores (T, C)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError
from watchdog.detectors.kernels import SceneFrame, end_effector_mask
from watchdog.detectors.torch_detector import (
    TorchDetector,
    TrainConfig,
    WindowTensors,
    _positive,
    chunks,
    mlp,
    sinusoid,
    to_device,
)
from watchdog.detectors.windows import FrameRing, window_frame_index

__all__ = [
    "PRESETS",
    "AERecon",
    "LogpZO",
    "LopO",
    "WindowModelConfig",
]


@dataclasses.dataclass(frozen=True)
class WindowModelConfig(TrainConfig):
    """Hyperparameters of the window baselines (training defaults as paper Table 6).

    Attributes:
        window: Observation window m (as GnnT's, 20).
        hidden: Width of the MLP layers.
        depth: Number of hidden layers.
        latent: Autoencoder bottleneck (ae-recon).
        time_dim: Sinusoidal embedding size of the flow time τ (logpzo, lopo).
        ode_steps: Euler steps of the lopO likelihood ODE.
        n_probes: Hutchinson probe vectors per ODE step (lopo).
        std_floor: Floor of the per-dimension feature std (image-normalised units).
    """

    window: int = 20
    hidden: int = 256
    depth: int = 3
    latent: int = 32
    time_dim: int = 32
    ode_steps: int = 10
    n_probes: int = 2
    std_floor: float = 1e-2

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive(self, "window", "hidden", "depth", "latent", "time_dim", "ode_steps", "n_probes")
        if not self.std_floor > 0:
            raise ConfigError(f"std_floor must be > 0, got {self.std_floor}")


PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "cpu": {"hidden": 128, "epochs": 15, "patience": 4, "train_stride": 2},
    "tiny": {
        "window": 6,
        "hidden": 32,
        "depth": 2,
        "latent": 8,
        "time_dim": 8,
        "ode_steps": 3,
        "n_probes": 1,
        "batch_size": 64,
        "epochs": 2,
        "patience": None,
        "val_fraction": 0.25,
    },
}
# Scene-frame twins of every preset (issue #17: view-invariant inputs), e.g. ``cpu-scene``.
PRESETS |= {
    f"{k}-{frame}": {**v, "frame": frame}
    for k, v in list(PRESETS.items())
    for frame in ("scene", "objects")
}


class WindowFeatures(nn.Module):
    """(B, m, C, 2) windows and (B, m, C) validity -> (B, 3 m C) features.

    The first 2 m C dimensions are the standardised positions (0 where invalid), the last m C
    the validity flags.
    """

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    def fit(self, x: torch.Tensor, xv: torch.Tensor, floor: float) -> None:
        """Per-dimension mean and std over the valid entries of (B, m, C, 2) windows."""
        f = x.reshape(x.shape[0], -1).double()
        m = self.mask(xv).double()
        n = m.sum(0).clamp_min(1.0)
        mean = (f * m).sum(0) / n
        var = (((f - mean) ** 2) * m).sum(0) / n
        self.mean.copy_(mean.float())
        self.std.copy_(var.sqrt().clamp_min(floor).float())

    def forward(self, x: torch.Tensor, xv: torch.Tensor) -> torch.Tensor:
        z = (x.reshape(x.shape[0], -1) - self.mean) / self.std
        z = torch.where(self.mask(xv), z, 0.0)  # placeholders never reach the model
        return torch.cat([z, xv.reshape(xv.shape[0], -1).to(z.dtype)], dim=-1)

    @staticmethod
    def mask(xv: torch.Tensor) -> torch.Tensor:
        """(B, m, C) -> (B, 2 m C) bool: which position dimensions are observed."""
        return xv[..., None].expand(*xv.shape, 2).reshape(xv.shape[0], -1)


def feature_dim(window: int, C: int) -> int:
    """D = 3 m C: positions (2 m C) and validity (m C)."""
    return 3 * window * C


class AENet(nn.Module):
    """MLP autoencoder over window features."""

    def __init__(self, cfg: Any, dim: int) -> None:
        super().__init__()
        self.features = WindowFeatures(dim // 3 * 2)
        hid = [cfg.hidden] * cfg.depth
        self.encoder = mlp([dim, *hid, cfg.latent])
        self.decoder = mlp([cfg.latent, *hid, dim])

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(f))


class VelocityNet(nn.Module):
    """Flow-matching velocity field v(x, τ) over window features (SiLU MLP)."""

    def __init__(self, cfg: Any, dim: int) -> None:
        super().__init__()
        self.features = WindowFeatures(dim // 3 * 2)
        self.time_dim = cfg.time_dim
        self.net = mlp([dim + cfg.time_dim, *[cfg.hidden] * cfg.depth, dim], act=nn.SiLU)

    def forward(self, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        emb = sinusoid(tau * 1000.0, self.time_dim)
        return self.net(torch.cat([x, emb], dim=-1))


class _WindowStream:
    """Rolling window of the last m frames; one window-score pass per step."""

    def __init__(self, det: WindowDetector, template: Episode) -> None:
        self.det = det
        H, W = template.image_size
        self.wh = np.array([W, H], dtype=np.float64)
        cfg = det.resolved_config()
        self.frame = SceneFrame(cfg.frame, end_effector_mask(det.entity_names_))
        self.ring: FrameRing[tuple[torch.Tensor, torch.Tensor]] = FrameRing(cfg.window)
        self._last: tuple[torch.Tensor, torch.Tensor] | None = None

    def update(self, positions: np.ndarray, valid: np.ndarray) -> float:
        vn = np.asarray(valid, dtype=bool)
        pn = self.frame.push(np.asarray(positions, dtype=np.float64) / self.wh, vn)
        p = torch.as_tensor(pn, dtype=torch.float32)
        v = torch.tensor(vn)
        self.ring.push((p, v))
        win = self.ring.window()
        x = torch.stack([f[0] for f in win])[None]
        xv = torch.stack([f[1] for f in win])[None]
        self._last = (x, xv)
        return float(self.det._window_scores(x, xv)[0])

    @property
    def entity_scores_(self) -> np.ndarray | None:
        """(C,) attribution of the last window (computed when read, so ``update`` costs no more)."""
        if self._last is None or not self.det.can_attribute():
            return None
        return self.det._window_entity_scores(*self._last)[0]


class WindowDetector(TorchDetector):
    """Base of the window baselines: features, batched and streamed window scoring."""

    name: ClassVar[str] = "window-base"
    config_cls = WindowModelConfig
    presets: ClassVar[Mapping[str, Mapping[str, Any]]] = PRESETS

    def _window_spec(self, cfg: Any) -> tuple[int, int]:
        return cfg.window, 0

    def _net(self, cfg: Any, dim: int) -> nn.Module:
        raise NotImplementedError

    def _build_model(self, cfg: Any, C: int, train: WindowTensors | None) -> nn.Module:
        model: Any = self._net(cfg, feature_dim(cfg.window, C))
        if train is not None:
            b = train.batch(torch.arange(train.n))
            model.features.fit(b["x"].cpu(), b["xv"].cpu(), cfg.std_floor)
        return model

    def _window_scores(self, x: torch.Tensor, xv: torch.Tensor) -> np.ndarray:
        """(B, m, C, 2), (B, m, C) -> (B,) float64 scores of the windows."""
        raise NotImplementedError

    def _window_entity_scores(self, x: torch.Tensor, xv: torch.Tensor) -> np.ndarray:
        """(B, m, C, 2), (B, m, C) -> (B, C) float64 attribution of the windows."""
        raise NotImplementedError

    def _windows(self, episode: Episode, fn: Any, shape: tuple[int, ...]) -> np.ndarray:
        """``fn`` over every step's window, all windows stacked in chunks."""
        cfg = self.resolved_config()
        pos = torch.as_tensor(self._positions(episode), dtype=torch.float32)
        valid = torch.tensor(episode.valid)
        idx = torch.as_tensor(window_frame_index(episode.T, cfg.window))
        out = np.zeros(shape)
        for sl in chunks(episode.T, 256):
            out[sl] = fn(pos[idx[sl]], valid[idx[sl]])
        return out

    def _score(self, episode: Episode) -> np.ndarray:
        return self._windows(episode, self._window_scores, (episode.T,))

    def _entity_scores(self, episode: Episode) -> np.ndarray:
        return self._windows(episode, self._window_entity_scores, (episode.T, episode.C))

    def stream(self, template: Episode) -> _WindowStream:
        """Incremental scorer equal to ``score`` (to float32 batching reassociation)."""
        self._check_episode(template)
        return _WindowStream(self, template)


class AERecon(WindowDetector):
    """AE-Recon [41]: window autoencoder, score = masked reconstruction MSE."""

    name: ClassVar[str] = "ae-recon"
    supports_entity_scores: ClassVar[bool] = True  # per-entity reconstruction error

    def _net(self, cfg: Any, dim: int) -> nn.Module:
        return AENet(cfg, dim)

    def _window_entity_scores(self, x: torch.Tensor, xv: torch.Tensor) -> np.ndarray:
        """Entity c's share of the masked MSE: its squared errors over all observed entries."""
        model = self.model_
        with torch.inference_mode():
            f = model.features(x, xv)
            m = WindowFeatures.mask(xv).to(f.dtype)
            d = m.shape[-1]
            err = ((model(f)[:, :d] - f[:, :d]) ** 2) * m  # (B, 2 m C), layout (m, C, 2)
            per = err.reshape(x.shape).sum((1, 3))  # (B, C)
            return (per / m.sum(-1, keepdim=True).clamp_min(1.0)).double().numpy()

    @staticmethod
    def _errors(model: Any, x: torch.Tensor, xv: torch.Tensor) -> torch.Tensor:
        f = model.features(x, xv)
        m = WindowFeatures.mask(xv).to(f.dtype)  # error over the observed positions only
        d = m.shape[-1]
        return (((model(f)[:, :d] - f[:, :d]) ** 2) * m).sum(-1) / m.sum(-1).clamp_min(1.0)

    def _loss(
        self, model: Any, batch: dict[str, torch.Tensor], gen: torch.Generator | None
    ) -> torch.Tensor:
        return self._errors(model, batch["x"], batch["xv"]).mean()

    def _window_scores(self, x: torch.Tensor, xv: torch.Tensor) -> np.ndarray:
        with torch.inference_mode():
            return self._errors(self.model_, x, xv).double().numpy()


class _FlowMatching(WindowDetector):
    """Shared flow-matching training (data at τ = 0, N(0, I) at τ = 1)."""

    def _net(self, cfg: Any, dim: int) -> nn.Module:
        return VelocityNet(cfg, dim)

    def _loss(
        self, model: Any, batch: dict[str, torch.Tensor], gen: torch.Generator | None
    ) -> torch.Tensor:
        f = model.features(batch["x"], batch["xv"])
        if gen is None:  # evaluation: a fixed draw, so the held-out loss is deterministic
            gen = torch.Generator().manual_seed(0)
        # host draws (device-independent), copied from pinned memory on CUDA
        z = to_device(torch.randn(f.shape, generator=gen), f.device)
        tau = to_device(torch.rand(f.shape[0], generator=gen), f.device)
        xt = (1 - tau[:, None]) * f + tau[:, None] * z
        return ((model(xt, tau) - (z - f)) ** 2).mean()


class LogpZO(_FlowMatching):
    """logpZO (FAIL-Detect [10]): score = ‖O + v(O, 0)‖², the one-step noise estimate's norm."""

    name: ClassVar[str] = "logpzo"
    supports_entity_scores: ClassVar[bool] = True  # per-entity part of ‖Z_O‖²

    def _window_scores(self, x: torch.Tensor, xv: torch.Tensor) -> np.ndarray:
        model = self.model_
        with torch.inference_mode():
            f = model.features(x, xv)
            z = f + model(f, torch.zeros(f.shape[0]))
            return (z.double() ** 2).sum(-1).numpy()

    def _window_entity_scores(self, x: torch.Tensor, xv: torch.Tensor) -> np.ndarray:
        """Entity c's part of ‖O + v(O, 0)‖²: its position then validity dimensions."""
        model = self.model_
        with torch.inference_mode():
            f = model.features(x, xv)
            z2 = (f + model(f, torch.zeros(f.shape[0]))).double() ** 2  # (B, 3 m C)
            d = 2 * xv[0].numel()
            pos = z2[:, :d].reshape(*x.shape).sum((1, 3))  # (B, C)
            val = z2[:, d:].reshape(*xv.shape).sum(1)
            return (pos + val).numpy()


class LopO(_FlowMatching):
    """lopO (FAIL-Detect [10]): score = −log p(O), ODE integration + seeded Hutchinson probes."""

    name: ClassVar[str] = "lopo"

    def _build_model(self, cfg: Any, C: int, train: WindowTensors | None) -> nn.Module:
        model = super()._build_model(cfg, C, train)
        dim = feature_dim(cfg.window, C)
        gen = torch.Generator().manual_seed(self.seed + 1)
        probes = torch.randint(0, 2, (cfg.ode_steps, cfg.n_probes, dim), generator=gen) * 2 - 1
        model.register_buffer("probes", probes.to(torch.float32))  # saved with the weights
        return model

    def _window_scores(self, x: torch.Tensor, xv: torch.Tensor) -> np.ndarray:
        model = self.model_
        steps, n_probes, D = model.probes.shape
        with torch.no_grad():
            xk = model.features(x, xv)
        div = torch.zeros(xk.shape[0], dtype=torch.float64)
        with torch.enable_grad():
            for k in range(steps):  # Euler: x_{k+1} = x_k + v(x_k, τ_k) / steps
                xr = xk.detach().requires_grad_(True)
                v = model(xr, torch.full((xr.shape[0],), k / steps))
                tr = torch.zeros(xr.shape[0])
                for p in range(n_probes):
                    eps = model.probes[k, p].expand_as(v)
                    (g,) = torch.autograd.grad(v, xr, eps, retain_graph=p < n_probes - 1)
                    tr = tr + (g * eps).sum(-1)  # εᵀ (∂v/∂x) ε
                div += tr.detach().double() / (n_probes * steps)
                xk = (xr + v / steps).detach()
        x1 = xk.double()
        nll = 0.5 * (x1**2).sum(-1) + 0.5 * D * math.log(2 * math.pi) - div
        return nll.numpy()
