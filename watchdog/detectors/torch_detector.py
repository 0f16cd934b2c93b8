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
the nominal data.

Device and precision are run options, not model hyperparameters: ``device`` ("auto"/None = cuda
when present, "cpu", "cuda", "cuda:N"; :func:`resolve_device`) and ``precision`` ("fp32", or
mixed precision "bf16"/"fp16" through ``torch.autocast``, fp16 with a ``GradScaler``;
:func:`amp_policy`) choose where and how training runs. The fitted model is always moved to
the CPU in float32, where ``score`` and ``stream`` run, so a saved model loads on any machine;
the saved header records ``device`` as None (:meth:`TorchDetector._header`). On CUDA the window
tensors live on the device, batches are gathered there from index tensors, and the host-made
tensors (the epoch order, the seeded noise) are copied from pinned memory without blocking
(:func:`to_device`).

Checkpoint layout (no pickle anywhere)::

    MODEL/detector.json        the BaseDetector header (name, format, entities, params)
    MODEL/weights.safetensors  "model.*" state dict, "extra.*" fitted tensors
    MODEL/model.json           payload_version, resolved config, entity list and classes,
                               T_max, normalisation, training history, and where it was
                               trained ("training": device and precision)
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
    """``None``/"auto" -> cuda when available, else cpu; other names parsed, not checked."""
    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        return torch.device(str(device))
    except RuntimeError as exc:
        raise ConfigError(f"unknown device {device!r} ({exc})") from None


def resolve_device(device: str | None) -> torch.device:
    """:func:`pick_device`, then checked to exist (training runs there).

    Raises:
        ConfigError: An unknown name, a CUDA device without CUDA, or a CUDA index out of range
            (one line naming the device).
    """
    dev = pick_device(device)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            why = "torch has no CUDA build" if torch.version.cuda is None else "no GPU visible"
            raise ConfigError(
                f"device {device!r}: CUDA is not available ({why}); use --device cpu or auto"
            )
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError(
                f"device {device!r}: only {torch.cuda.device_count()} CUDA device(s) visible"
            )
    elif dev.type != "cpu":
        raise ConfigError(f"device {device!r}: training runs on 'cpu' or 'cuda' devices only")
    return dev


#: Training precisions: float32, or mixed precision with bfloat16 / float16 autocast.
PRECISIONS = ("fp32", "bf16", "fp16")


@dataclasses.dataclass(frozen=True)
class AmpPolicy:
    """How a training step runs on one device: autocast dtype (None = plain float32) and
    whether the loss is scaled (fp16: its small range underflows gradients otherwise)."""

    device_type: str
    dtype: torch.dtype | None
    scale_loss: bool

    def autocast(self) -> contextlib.AbstractContextManager[Any]:
        """``torch.autocast`` for mixed precision; a no-op context in float32, so the fp32
        path runs exactly the operations it ran before mixed precision existed."""
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device_type, dtype=self.dtype)

    def scaler(self) -> torch.amp.GradScaler | None:
        """A fresh ``GradScaler`` for fp16, else None."""
        return torch.amp.GradScaler(self.device_type) if self.scale_loss else None


def amp_policy(device: torch.device, precision: str) -> AmpPolicy:
    """The :class:`AmpPolicy` of ``precision`` (:data:`PRECISIONS`) on ``device``.

    bf16 autocasts matmuls and convolutions to bfloat16 (float32's exponent range: no loss
    scaling); fp16 to float16 with a ``GradScaler``. Reductions and the losses' sums stay in
    float32 where autocast lists them so; parameters and optimiser state stay float32.

    Raises:
        ConfigError: An unknown precision, or bf16 on a GPU without bfloat16 support.
    """
    if precision not in PRECISIONS:
        raise ConfigError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "fp32":
        return AmpPolicy(device.type, None, False)
    if precision == "bf16":
        if device.type == "cuda" and not torch.cuda.is_bf16_supported():
            raise ConfigError(f"precision 'bf16': {device} has no bfloat16 support; use fp16")
        return AmpPolicy(device.type, torch.bfloat16, False)
    return AmpPolicy(device.type, torch.float16, True)


def to_device(t: torch.Tensor, device: torch.device) -> torch.Tensor:
    """A host tensor on ``device``: unchanged on the CPU; on CUDA copied from pinned memory
    without blocking (the copy overlaps the work queued before it on the stream; PyTorch's
    caching host allocator keeps the pinned buffer until the copy is done)."""
    if device.type == "cpu" or t.device == device:
        return t
    if t.device.type == "cpu":
        return t.pin_memory().to(device, non_blocking=True)
    return t.to(device)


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

    The frames, validity, index arrays and progress are made tensors once, on ``device``
    (pinned and copied without blocking on CUDA); a batch is a set of tensor gathers from
    them, no Python loop and no NumPy round trip. :meth:`batch` gathers each entry when it is
    first read (:class:`WindowBatch`), so a model pays only for what its loss reads: GnnT
    reads the distinct frames (``fpos``/``fvalid``/``inv``), the window baselines ``x``/``xv``.

    Batch shapes::

        x         (B, m, C, 2)  float32 window positions (image-normalised)
        xv        (B, m, C)     bool validity
        progress  (B,)          float32 in [0, 1]
        y         (B, L, C, 2)  float32 future positions (L may be 0)
        yv        (B, L, C)     bool
        fpos      (F, C, 2)     the F distinct frames of the batch's windows, in frame order
        fvalid    (F, C)
        inv       (B, m)        rows of ``fpos`` forming each window (x == fpos[inv])
    """

    def __init__(self, ws: WindowSet, device: torch.device) -> None:
        self.n = len(ws)
        self.device = device
        self.pos = to_device(torch.as_tensor(ws.positions, dtype=torch.float32), device)
        self.valid = to_device(torch.as_tensor(ws.valid), device)
        self.fidx = to_device(torch.as_tensor(ws.frame_index), device)
        self.tidx = to_device(torch.as_tensor(ws.target_index), device)
        self.prog = to_device(torch.as_tensor(ws.progress, dtype=torch.float32), device)
        self.episode = torch.as_tensor(ws.episode)  # host: epoch_order draws on the host

    def batch(self, idx: torch.Tensor) -> WindowBatch:
        """The windows ``idx`` (B,) as a lazily gathered :class:`WindowBatch`."""
        return WindowBatch(self, to_device(idx, self.device))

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


class WindowBatch(dict[str, torch.Tensor]):
    """A batch of :class:`WindowTensors` whose entries are gathered when first read.

    A ``dict`` (the ``_loss`` hooks index it by name): a missing key is computed by
    :meth:`__missing__` and kept. Only ``batch[key]`` gathers; ``get``/``in`` see the entries
    read so far.
    """

    def __init__(self, data: WindowTensors, idx: torch.Tensor) -> None:
        super().__init__()
        self._data = data
        self._idx = idx

    def __missing__(self, key: str) -> torch.Tensor:
        d, idx = self._data, self._idx
        if key in ("fpos", "fvalid", "inv"):
            uniq, inv = distinct_rows(rows(d.fidx, idx))
            self.update(fpos=rows(d.pos, uniq), fvalid=rows(d.valid, uniq), inv=inv)
            return self[key]
        if key in ("x", "xv"):
            table, index = (d.pos if key == "x" else d.valid), rows(d.fidx, idx)
        elif key in ("y", "yv"):
            table, index = (d.pos if key == "y" else d.valid), rows(d.tidx, idx)
        elif key == "progress":
            table, index = d.prog, idx
        else:
            raise KeyError(key)
        value = self[key] = rows(table, index)
        return value


def rows(table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``table[index]`` for an integer index tensor, through ``index_select`` (the same copy,
    about 2.5x faster than advanced indexing for these small rows on the CPU).

    Shapes: table (R, ...), index (...) -> (*index.shape, ...).
    """
    return table.index_select(0, index.reshape(-1)).view(*index.shape, *table.shape[1:])


def distinct_rows(f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``torch.unique(f, return_inverse=True)`` for non-negative integer indices, without a sort.

    The values of ``f`` are marked in a boolean table over ``[min, max]``; the distinct values
    are the marked positions (ascending, as ``unique`` returns them) and the inverse is the
    running count of marks. A batch's windows are runs of nearby frames, so the table is small
    and this is a few linear passes instead of sorting B·m indices.

    Shapes: f (...) int64 -> uniq (F,), inv (...) with ``uniq[inv] == f``.
    """
    if f.numel() == 0:
        return f.reshape(0), torch.zeros_like(f)
    lo, hi = torch.aminmax(f)
    g = (f - lo).reshape(-1)
    mark = torch.zeros(int(hi - lo) + 1, dtype=torch.bool, device=f.device)
    mark.index_fill_(0, g, True)
    uniq = mark.nonzero().squeeze(1) + lo
    remap = torch.cumsum(mark, 0, dtype=torch.int32) - 1  # exact: spans < 2**31 frames
    return uniq, remap.index_select(0, g).view(f.shape).long()


class TorchDetector(BaseDetector):
    """Base of the torch detectors: config resolution, seeded training, checkpoints.

    Subclasses set ``config_cls``, ``presets`` (and ``variant`` for ablations) and implement
    ``_window_spec``, ``_build_model``, ``_loss`` and the scoring hooks.

    Args:
        preset: Named hyperparameter set, e.g. "paper" (Table 6), "cpu", "tiny".
        config: Overrides of single config fields (JSON values).
        epochs: Overrides the preset's epoch count.
        seed: Seeds initialisation, the validation split, shuffling and noise.
        device: Where training runs: "cpu", "cuda", "cuda:N", or None/"auto" for cuda when
            present (:func:`resolve_device`). A run option: the fitted model is CPU float32
            whatever the device, and the saved header stores None.
        progress: Show a tqdm bar with the loss while training.
        precision: Training arithmetic, "fp32" (default; the CPU same-seed guarantee holds
            for it only) or mixed precision "bf16" / "fp16" (:func:`amp_policy`), on any device.
    """

    name: ClassVar[str] = "torch-base"
    config_cls: ClassVar[type[TrainConfig]] = TrainConfig
    presets: ClassVar[Mapping[str, Mapping[str, Any]]] = {"paper": {}}
    variant: ClassVar[Mapping[str, Any]] = {}

    model_: Any
    training_: dict[str, str]  # where it was trained: device, precision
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
        precision: str = "fp32",
    ) -> None:
        self.preset = preset
        self.config = config
        self.epochs = epochs
        self.seed = seed
        self.device = device
        self.progress = progress
        self.precision = precision

    #: Marks detectors whose training takes the ``device`` and ``precision`` run options
    #: (``watchdog fit/benchmark --device/--precision`` set them on these only).
    trains_on_device: ClassVar[bool] = True

    @classmethod
    def from_preset(cls, preset: str, **params: Any) -> Self:
        """The detector with ``preset`` (``registry.make_detector(name, preset=...)``)."""
        return cls(preset=preset, **params)

    # ------------------------------------------------------------ config
    def resolved_config(self) -> Any:
        """The frozen config: defaults <- preset <- variant <- config <- epochs.

        Also refuses an unknown ``precision`` (a run option, checked here so that
        ``build_detector`` refuses it before any data is read).
        """
        if self.precision not in PRECISIONS:
            raise ConfigError(
                f"{self.name}: precision must be one of {PRECISIONS}, got {self.precision!r}"
            )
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
        device = resolve_device(self.device)
        amp = amp_policy(device, self.precision)
        with seeded(self.seed):  # deterministic algorithms on every device (see seeded)
            train = WindowTensors(train_ws, device)
            val = WindowTensors(val_ws, device) if len(val_ws) else None
            model = self._build_model(cfg, len(classes), train).to(device)
            model, history = self._train(cfg, model, train, val, amp)
            model = model.to("cpu", torch.float32).eval()
            self.model_ = model
            self.history_ = history
            self.training_ = {"device": str(device), "precision": self.precision}
            held = val_ws if len(val_ws) else train_ws
            self._after_fit(cfg, model, WindowTensors(held, torch.device("cpu")))

    def _train(
        self,
        cfg: Any,
        model: nn.Module,
        train: WindowTensors,
        val: WindowTensors | None,
        amp: AmpPolicy,
    ) -> tuple[nn.Module, list[dict[str, float]]]:
        """The seeded epochs with early stopping; returns the best model and the history.

        Host-side randomness (epoch order, noise) comes from one CPU ``torch.Generator``, so
        the draws do not depend on the device. The summed loss stays a device tensor (float64,
        the same sums as Python floats) and is read once per epoch: no device sync per step.
        """
        from tqdm.auto import tqdm

        device = train.device
        gen = torch.Generator().manual_seed(self.seed)
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        scaler = amp.scaler()
        best, best_state, bad = math.inf, None, 0
        history: list[dict[str, float]] = []
        bar = tqdm(range(cfg.epochs), desc=self.name, disable=not self.progress, leave=False)
        for epoch in bar:
            t_epoch = time.perf_counter()
            model.train()
            perm = train.epoch_order(cfg.segment, gen)
            if cfg.max_windows_per_epoch is not None:
                perm = perm[: cfg.max_windows_per_epoch]
            perm = to_device(perm, device)  # one copy per epoch; batches slice it there
            total = torch.zeros((), dtype=torch.float64, device=device)
            for b in range(0, len(perm), cfg.batch_size):
                idx = perm[b : b + cfg.batch_size]
                with amp.autocast():
                    loss = self._loss(model, train.batch(idx), gen)
                opt.zero_grad(set_to_none=True)
                self._step(model, opt, loss, scaler, cfg.grad_clip)
                total += loss.detach().double() * len(idx)
            train_loss = float(total) / len(perm)
            val_loss = self._eval_loss(model, val, cfg.batch_size, amp) if val else train_loss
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
        return model, history

    @staticmethod
    def _step(
        model: nn.Module,
        opt: torch.optim.Optimizer,
        loss: torch.Tensor,
        scaler: torch.amp.GradScaler | None,
        grad_clip: float | None,
    ) -> None:
        """One optimiser step; with a ``GradScaler`` (fp16) the gradients are unscaled before
        clipping and a step with inf/NaN gradients is skipped (the scaler then shrinks)."""
        if scaler is None:
            loss.backward()  # type: ignore[no-untyped-call]
            if grad_clip is not None:
                nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
            opt.step()
            return
        scaler.scale(loss).backward()  # type: ignore[no-untyped-call]
        if grad_clip is not None:
            scaler.unscale_(opt)
            nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
        scaler.step(opt)
        scaler.update()

    def _eval_loss(
        self,
        model: nn.Module,
        data: WindowTensors,
        batch_size: int,
        amp: AmpPolicy | None = None,
    ) -> float:
        """Mean loss over ``data`` in evaluation mode (under the training precision)."""
        model.eval()
        total = torch.zeros((), dtype=torch.float64, device=data.device)
        ctx = amp.autocast if amp is not None else contextlib.nullcontext
        with torch.no_grad(), ctx():
            for b in range(0, data.n, batch_size):
                idx = torch.arange(b, min(b + batch_size, data.n), device=data.device)
                total += self._loss(model, data.batch(idx), None).detach().double() * len(idx)
        return float(total) / max(data.n, 1)

    def _header(self) -> dict[str, Any]:
        """The saved header; ``device`` is stored as None (a run option: a model trained on a
        GPU loads, and refits, on any machine)."""
        header = super()._header()
        header["params"] = {**header["params"], "device": None}
        return header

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
            "training": self.training_,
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
        raw = typing.cast(dict[str, Any], meta).get("training")
        self.training_ = dict(raw) if isinstance(raw, dict) else {}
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
