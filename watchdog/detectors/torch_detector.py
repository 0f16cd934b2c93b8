"""Shared plumbing of the torch detectors: configs, seeded training loop, safetensors checkpoints.

:class:`TorchDetector` is a :class:`~watchdog.detectors.base.BaseDetector` whose constructor takes a
preset name, a ``config`` dict of overrides, and a few top-level run options (epochs, seed,
device, progress), all plain JSON values stored unchanged (scikit-learn contract). The
architecture and training hyperparameters live in a frozen dataclass (a subclass of
:class:`TrainConfig`) resolved as ``defaults <- preset <- variant <- config <- epochs``, where
``variant`` is the class-level override of an ablation (paper A.1-A.4).

Training (paper Table 6: AdamW, lr 1e-3, weight decay 1e-4, batch 256) runs inside
``torch.random.fork_rng`` with ``torch.manual_seed(seed)`` and an explicit ``torch.Generator``
for shuffling and noise, with deterministic algorithms switched on for the duration on every
device (:func:`seeded`), so two fits with the same seed agree bit for bit on the CPU, and the
caller's global RNG and determinism state is untouched. On CUDA the same seed is best-effort
only (see :func:`seeded` for why); the guarantee is CPU-only. Early stopping watches the loss on a seeded, episode-level held-out part of
the nominal data. The device is cuda when present (``device=None``); the fitted model is moved
to the CPU in float32, where ``score`` and ``stream`` run.

Checkpoint layout (no pickle anywhere)::

    MODEL/detector.json        the BaseDetector header (name, format, entities, params)
    MODEL/weights.safetensors  "model.*" state dict, "extra.*" fitted tensors
    MODEL/model.json           payload_version, resolved config, entity list and classes,
                               T_max, normalisation, training history
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import time
import typing
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
import torch
from torch import nn

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, DatasetError, EntityMismatchError, WatchdogError
from watchdog.core.params import TorchPayload, validate
from watchdog.detectors.base import BaseDetector
from watchdog.detectors.kernels import FRAMES, end_effector_mask, to_frame
from watchdog.detectors.windows import WindowSet, build_windows, split_episodes

PAYLOAD_VERSION = 2  # 2: validity is a network input (models of version 1 do not load)
NORMALISATION = {"positions": "pixels / (W, H) of the episode's image_size, so [0, 1] in-image"}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings shared by every torch detector (paper Table 6 defaults).

    Attributes:
        epochs: Maximum passes over the training windows.
        batch_size: Windows per optimiser step.
        lr: AdamW learning rate.
        weight_decay: AdamW weight decay.
        val_fraction: Share of nominal episodes held out for early stopping (episode level).
        patience: Epochs without a held-out improvement before stopping; None disables.
        grad_clip: Max global gradient norm; None disables.
        train_stride: Use every ``train_stride``-th window start of each episode.
        max_windows_per_epoch: Cap on windows drawn per epoch (a random subset); None = all.
        segment: Batches are made of shuffled runs of ``segment`` consecutive windows of one
            episode (1 = independently shuffled windows). Runs share frames, so a per-frame
            encoder (GnnT's GATv2) runs once per distinct frame of the batch.
        frame: Input coordinates (not in the paper, issue #17): ``"image"`` (the paper's
            image-normalised positions), ``"scene"`` (relative to the initial scene centroid)
            or ``"objects"`` (objects relative to their initial centroid, end effectors in
            image coordinates), :class:`~watchdog.detectors.kernels.SceneFrame` as TPC's ``frame``, for
            training windows, targets and scoring alike.
    """

    epochs: int = 100
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    val_fraction: float = 0.2
    patience: int | None = 10
    grad_clip: float | None = 1.0
    train_stride: int = 1
    max_windows_per_epoch: int | None = None
    segment: int = 1
    frame: str = "image"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):  # JSON round trip: lists back to tuples
                object.__setattr__(self, f.name, tuple(v))
        _positive(self, "epochs", "batch_size", "train_stride", "segment")
        if self.frame not in FRAMES:
            raise ConfigError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        if not self.lr > 0 or self.weight_decay < 0:
            raise ConfigError(
                f"lr must be > 0 and weight_decay >= 0, got {self.lr}, {self.weight_decay}"
            )
        if not 0 <= self.val_fraction < 1:
            raise ConfigError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.patience is not None and self.patience < 1:
            raise ConfigError(f"patience must be >= 1 or None, got {self.patience}")
        if self.max_windows_per_epoch is not None and self.max_windows_per_epoch < 1:
            raise ConfigError(
                f"max_windows_per_epoch must be >= 1, got {self.max_windows_per_epoch}"
            )


def _positive(cfg: Any, *names: str) -> None:
    for n in names:
        v = getattr(cfg, n)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ConfigError(f"{type(cfg).__name__}.{n} must be a positive integer, got {v!r}")


def pick_device(device: str | None) -> torch.device:
    """``None``/"auto" -> cuda when available, else cpu."""
    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        return torch.device(str(device))
    except RuntimeError as exc:
        raise ConfigError(f"unknown device {device!r} ({exc})") from None


#: cuBLAS workspace setting that makes its matmuls reproducible on CUDA >= 10.2 (PyTorch notes,
#: "Reproducibility"). cuBLAS reads it once, when the process first creates a handle.
CUBLAS_WORKSPACE = ":4096:8"


@contextlib.contextmanager
def seeded(seed: int, deterministic: bool = True) -> Iterator[None]:
    """Fork the global torch RNGs, seed them, and (``deterministic``) ask for deterministic
    algorithms; restore everything on exit, so no global state is left changed.

    With ``deterministic``: ``torch.use_deterministic_algorithms(True, warn_only=True)`` (an op
    without a deterministic kernel warns instead of failing), ``cudnn.deterministic = True``
    and ``cudnn.benchmark = False``, and ``CUBLAS_WORKSPACE_CONFIG`` set to
    :data:`CUBLAS_WORKSPACE` when unset. All are restored on exit.

    Same-seed guarantee: bit for bit on the CPU (tested). On CUDA it is documented as
    best-effort, not guaranteed, and untested here (no GPU on the development machines):
    cuBLAS reads ``CUBLAS_WORKSPACE_CONFIG`` only when the process first touches it, so the
    variable set here helps only if this is the first CUDA work (export it beforehand to be
    sure); and torch-geometric's GATv2 message aggregation scatters with atomic adds, which
    have no deterministic CUDA kernel for every reduction, so two CUDA fits may differ in the
    last bits and drift apart over training. For a reproducible model, train on the CPU
    (``device="cpu"``).
    """
    devices = list(range(torch.cuda.device_count())) if torch.cuda.is_available() else []
    was = torch.are_deterministic_algorithms_enabled()
    was_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    cudnn = torch.backends.cudnn
    was_cudnn = (cudnn.deterministic, cudnn.benchmark)
    env = os.environ.get("CUBLAS_WORKSPACE_CONFIG")
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(seed)
        if deterministic:
            torch.use_deterministic_algorithms(True, warn_only=True)
            cudnn.deterministic, cudnn.benchmark = True, False
            if env is None:
                os.environ["CUBLAS_WORKSPACE_CONFIG"] = CUBLAS_WORKSPACE
        try:
            yield
        finally:
            torch.use_deterministic_algorithms(was, warn_only=was_warn)
            cudnn.deterministic, cudnn.benchmark = was_cudnn
            if env is None:
                os.environ.pop("CUBLAS_WORKSPACE_CONFIG", None)


def sinusoid(positions: torch.Tensor, dim: int) -> torch.Tensor:
    """Vaswani et al. sinusoidal encoding: (...,) float positions -> (..., dim)."""
    half = (dim + 1) // 2
    freq = torch.exp(
        -math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=positions.device) / half
    )
    ang = positions.to(torch.float32)[..., None] * freq
    out = torch.stack([torch.sin(ang), torch.cos(ang)], dim=-1).flatten(-2)
    return out[..., :dim]


def mlp(sizes: list[int], act: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """Linear layers of the given widths with ``act`` between them (none after the last)."""
    layers: list[nn.Module] = []
    for k in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(sizes) - 2:
            layers.append(act())
    return nn.Sequential(*layers)


class WindowTensors:
    """A :class:`WindowSet` as tensors on one device, gathered into batches.

    Batch shapes::

        x         (B, m, C, 2)  float32 window positions (image-normalised)
        xv        (B, m, C)     bool validity
        progress  (B,)          float32 in [0, 1]
        y         (B, L, C, 2)  float32 future positions (L may be 0)
        yv        (B, L, C)     bool
        fpos      (F, C, 2)     the F distinct frames of the batch's windows
        fvalid    (F, C)
        inv       (B, m)        rows of ``fpos`` forming each window (x == fpos[inv])
    """

    def __init__(self, ws: WindowSet, device: torch.device) -> None:
        self.n = len(ws)
        self.pos = torch.as_tensor(ws.positions, dtype=torch.float32, device=device)
        self.valid = torch.as_tensor(ws.valid, device=device)
        self.fidx = torch.as_tensor(ws.frame_index, device=device)
        self.tidx = torch.as_tensor(ws.target_index, device=device)
        self.prog = torch.as_tensor(ws.progress, dtype=torch.float32, device=device)
        self.episode = torch.as_tensor(ws.episode)

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        idx = idx.to(self.fidx.device)
        f, t = self.fidx[idx], self.tidx[idx]
        uniq, inv = torch.unique(f, return_inverse=True)
        return {
            "x": self.pos[f],
            "xv": self.valid[f],
            "progress": self.prog[idx],
            "y": self.pos[t],
            "yv": self.valid[t],
            "fpos": self.pos[uniq],
            "fvalid": self.valid[uniq],
            "inv": inv,
        }

    def epoch_order(self, segment: int, gen: torch.Generator) -> torch.Tensor:
        """A shuffled order of all windows: runs of ``segment`` consecutive windows (same
        episode) in random order, each run starting at a random phase per epoch."""
        if segment <= 1:
            return torch.randperm(self.n, generator=gen)
        phase = int(torch.randint(0, segment, (1,), generator=gen))
        pos = torch.arange(self.n)
        # a new run starts at each episode start and every ``segment`` windows (shifted)
        start = torch.ones(self.n, dtype=torch.bool)
        start[1:] = self.episode[1:] != self.episode[:-1]
        first = torch.zeros(self.n, dtype=torch.int64)
        first[start] = pos[start]
        first = torch.cummax(first, 0).values
        run = (pos - first + phase) // segment
        key = self.episode * (self.n + 1) + run  # run id, unique across episodes
        _, run_id = torch.unique(key, return_inverse=True)
        n_runs = int(run_id.max()) + 1 if self.n else 0
        perm = torch.randperm(n_runs, generator=gen)
        return torch.argsort(perm[run_id] * (self.n + 1) + pos)


class TorchDetector(BaseDetector):
    """Base of the torch detectors: config resolution, seeded training, checkpoints.

    Subclasses set ``config_cls``, ``presets`` (and ``variant`` for ablations) and implement
    ``_window_spec``, ``_build_model``, ``_loss`` and the scoring hooks.

    Args:
        preset: Named hyperparameter set, e.g. "paper" (Table 6), "cpu", "tiny".
        config: Overrides of single config fields (JSON values).
        epochs: Overrides the preset's epoch count.
        seed: Seeds initialisation, the validation split, shuffling and noise.
        device: "cpu", "cuda", ... or None for cuda-when-present (training only).
        progress: Show a tqdm bar with the loss while training.
    """

    name: ClassVar[str] = "torch-base"
    config_cls: ClassVar[type[TrainConfig]] = TrainConfig
    presets: ClassVar[Mapping[str, Mapping[str, Any]]] = {"paper": {}}
    variant: ClassVar[Mapping[str, Any]] = {}

    model_: Any
    t_max_: int
    entity_classes_: np.ndarray
    n_classes_: int
    history_: list[dict[str, float]]  # per epoch: losses, windows, seconds

    def __init__(
        self,
        preset: str = "paper",
        config: dict[str, Any] | None = None,
        epochs: int | None = None,
        seed: int = 0,
        device: str | None = None,
        progress: bool = True,
    ) -> None:
        self.preset = preset
        self.config = config
        self.epochs = epochs
        self.seed = seed
        self.device = device
        self.progress = progress

    @classmethod
    def from_preset(cls, preset: str, **params: Any) -> Self:
        """The detector with ``preset`` (``registry.make_detector(name, preset=...)``)."""
        return cls(preset=preset, **params)

    # ------------------------------------------------------------ config
    def resolved_config(self) -> Any:
        """The frozen config: defaults <- preset <- variant <- config <- epochs."""
        if self.preset not in self.presets:
            raise ConfigError(
                f"{self.name}: unknown preset {self.preset!r}; known: {', '.join(self.presets)}"
            )
        merged: dict[str, Any] = {
            **self.presets[self.preset],
            **self.variant,
            **(self.config or {}),
        }
        if self.epochs is not None:
            merged["epochs"] = self.epochs
        return self._make_config(merged)

    def _make_config(self, values: Mapping[str, Any]) -> Any:
        known = {f.name for f in dataclasses.fields(self.config_cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"{self.name}: unknown config keys {unknown}; known: {sorted(known)}")
        return self.config_cls(**values)

    def _positions(self, episode: Episode) -> np.ndarray:
        """(T, C, 2) normalised positions in the config's ``frame`` (what the model reads)."""
        frame = self.resolved_config().frame
        ee = end_effector_mask(self.entity_names_)
        return to_frame(episode.normalized_positions, episode.valid, frame, ee)

    # ------------------------------------------------------------ hooks
    def _window_spec(self, cfg: Any) -> tuple[int, int]:
        """(window length m, horizon L) of the training windows."""
        raise NotImplementedError

    def _build_model(self, cfg: Any, C: int, train: WindowTensors | None) -> nn.Module:
        """A fresh model (``train`` is None when loading: buffers come from the state dict)."""
        raise NotImplementedError

    def _loss(
        self, model: nn.Module, batch: dict[str, torch.Tensor], gen: torch.Generator | None
    ) -> torch.Tensor:
        """Scalar loss of a batch; ``gen`` is the training generator (None: evaluation)."""
        raise NotImplementedError

    def _after_fit(self, cfg: Any, model: nn.Module, held_out: WindowTensors) -> None:
        """Fit score statistics on the held-out windows (CPU model, eval mode)."""

    def _extra_tensors(self) -> dict[str, torch.Tensor]:
        return {}

    def _load_extra(self, tensors: dict[str, torch.Tensor]) -> None:
        pass

    # ------------------------------------------------------------ training
    def _fit(self, episodes: list[Episode]) -> None:
        cfg = self.resolved_config()
        classes = np.asarray(episodes[0].entity_classes, dtype=np.int64)
        for ep in episodes[1:]:
            if not np.array_equal(ep.entity_classes, classes):
                raise EntityMismatchError(
                    f"{self.name}.fit: episode {ep.episode_id!r} has entity classes "
                    f"{ep.entity_classes.tolist()}, expected {classes.tolist()}"
                )
        self.entity_classes_ = classes
        self.n_classes_ = int(classes.max()) + 1
        self.t_max_ = max(ep.T for ep in episodes)
        m, L = self._window_spec(cfg)
        tr, va = split_episodes(len(episodes), cfg.val_fraction, self.seed)
        ee = end_effector_mask(self.entity_names_)
        train_ws = build_windows(
            [episodes[i] for i in tr], m, L, self.t_max_, cfg.train_stride, cfg.frame, ee
        )
        val_ws = build_windows(
            [episodes[i] for i in va], m, L, self.t_max_, cfg.train_stride, cfg.frame, ee
        )
        if len(train_ws) == 0:
            raise WatchdogError(
                f"{self.name}.fit: no training window: episodes must be longer than the "
                f"horizon L={L} steps"
            )
        device = pick_device(self.device)
        from tqdm.auto import tqdm

        with seeded(self.seed):  # deterministic algorithms on every device (see seeded)
            train = WindowTensors(train_ws, device)
            val = WindowTensors(val_ws, device) if len(val_ws) else None
            model = self._build_model(cfg, len(classes), train).to(device)
            gen = torch.Generator().manual_seed(self.seed)
            opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
            best, best_state, bad = math.inf, None, 0
            history: list[dict[str, float]] = []
            bar = tqdm(range(cfg.epochs), desc=self.name, disable=not self.progress, leave=False)
            for epoch in bar:
                t_epoch = time.perf_counter()
                model.train()
                perm = train.epoch_order(cfg.segment, gen)
                if cfg.max_windows_per_epoch is not None:
                    perm = perm[: cfg.max_windows_per_epoch]
                total = 0.0
                for b in range(0, len(perm), cfg.batch_size):
                    idx = perm[b : b + cfg.batch_size]
                    loss = self._loss(model, train.batch(idx), gen)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()  # type: ignore[no-untyped-call]
                    if cfg.grad_clip is not None:
                        nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                    opt.step()
                    total += float(loss.detach()) * len(idx)
                train_loss = total / len(perm)
                val_loss = self._eval_loss(model, val, cfg.batch_size) if val else train_loss
                history.append(
                    {
                        "epoch": epoch,
                        "train_loss": train_loss,
                        "val_loss": val_loss,
                        "windows": len(perm),
                        "seconds": time.perf_counter() - t_epoch,
                    }
                )
                bar.set_postfix(loss=f"{train_loss:.4g}", val=f"{val_loss:.4g}")
                if not math.isfinite(train_loss):
                    raise WatchdogError(f"{self.name}.fit: loss diverged at epoch {epoch}")
                if val_loss < best:
                    best, bad = val_loss, 0
                    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
                else:
                    bad += 1
                    if cfg.patience is not None and bad >= cfg.patience:
                        break
            bar.close()
            if best_state is not None:
                model.load_state_dict(best_state)
            model = model.to("cpu", torch.float32).eval()
            self.model_ = model
            self.history_ = history
            held = val_ws if len(val_ws) else train_ws
            self._after_fit(cfg, model, WindowTensors(held, torch.device("cpu")))

    def _eval_loss(self, model: nn.Module, data: WindowTensors, batch_size: int) -> float:
        model.eval()
        total = 0.0
        with torch.no_grad():
            for b in range(0, data.n, batch_size):
                idx = torch.arange(b, min(b + batch_size, data.n))
                total += float(self._loss(model, data.batch(idx), None)) * len(idx)
        return total / max(data.n, 1)

    # ------------------------------------------------------------ persistence
    def _write_payload(self, directory: Path) -> None:
        from safetensors.torch import save_file

        tensors = {
            f"model.{k}": v.detach().cpu().clone().contiguous()
            for k, v in self.model_.state_dict().items()
        }
        tensors.update(
            {
                f"extra.{k}": v.detach().cpu().clone().contiguous()
                for k, v in self._extra_tensors().items()
            }
        )
        save_file(tensors, directory / "weights.safetensors")
        meta = {
            "payload_version": PAYLOAD_VERSION,
            "detector": self.name,
            "config": dataclasses.asdict(self.resolved_config()),
            "entity_names": list(self.entity_names_),
            "entity_classes": self.entity_classes_.tolist(),
            "n_classes": self.n_classes_,
            "t_max": self.t_max_,
            "normalisation": NORMALISATION,
            "history": self.history_,
        }
        (directory / "model.json").write_text(json.dumps(meta, indent=2, sort_keys=True))

    def _read_payload(self, directory: Path) -> None:
        from safetensors.torch import load_file

        f = directory / "model.json"
        meta = self._read_meta(f)
        cfg = self._stored_config(f, meta["config"])
        if cfg != self.resolved_config():
            raise DatasetError(f"{f}: stored config differs from the one the params resolve to")
        self.entity_classes_ = np.asarray(meta["entity_classes"], dtype=np.int64)
        self.n_classes_ = int(meta["n_classes"])
        self.t_max_ = int(meta["t_max"])
        self.history_ = list(meta.get("history", []))
        try:
            tensors = load_file(directory / "weights.safetensors")
        except (OSError, RuntimeError, ValueError) as exc:
            raise DatasetError(f"{directory}: cannot read weights.safetensors ({exc})") from None
        with seeded(self.seed):  # building a model draws from the RNG: keep it off the global one
            model = self._build_model(cfg, len(self.entity_classes_), None)
        state = {k[6:]: v for k, v in tensors.items() if k.startswith("model.")}
        try:
            model.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            msg = str(exc).splitlines()[0]
            raise DatasetError(f"{directory}: weights do not fit the model ({msg})") from None
        self.model_ = model.to("cpu", torch.float32).eval()
        self._load_extra({k[6:]: v for k, v in tensors.items() if k.startswith("extra.")})

    def _read_meta(self, f: Path) -> TorchPayload:
        """``model.json``, its fields typed by :class:`~watchdog.core.params.TorchPayload`.

        The payload version is checked first: a file of another version may have other fields.
        """
        try:
            meta = json.loads(f.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{f}: cannot read model metadata ({exc})") from None
        if isinstance(meta, Mapping) and meta.get("payload_version") != PAYLOAD_VERSION:
            raise DatasetError(
                f"{f}: payload_version {meta.get('payload_version')!r} is not supported "
                f"(expected {PAYLOAD_VERSION})"
            )
        checked = validate(
            TorchPayload, meta, str(f), what="field", allow_extra=True, error=DatasetError
        )
        if checked["detector"] != self.name:
            raise DatasetError(f"{f}: holds a {checked['detector']!r} model, not {self.name!r}")
        if tuple(checked["entity_names"]) != self.entity_names_:
            raise EntityMismatchError(
                f"{f}: entity list {checked['entity_names']} does not match the header's "
                f"{list(self.entity_names_)}"
            )
        return typing.cast(TorchPayload, checked)

    def _stored_config(self, f: Path, values: dict[str, Any]) -> Any:
        """The config stored in ``f``, typed by the config dataclass (one line naming ``f``)."""
        validate(self.config_cls, values, f"{f} config", what="config key", error=DatasetError)
        try:
            return self._make_config(values)
        except ConfigError as exc:  # a value out of its range
            raise DatasetError(f"{f}: stored config: {exc}") from None


def chunks(n: int, size: int) -> Iterator[slice]:
    """Consecutive slices of ``range(n)`` of at most ``size``."""
    for b in range(0, n, size):
        yield slice(b, min(b + size, n))
