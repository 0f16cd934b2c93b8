"""Sliding observation windows shared by the learned detectors (GnnT, its ablations, baselines).

NumPy only: the torch models gather their batches from these index arrays, so a window is never
materialised twice and every model sees the same windows.

A window *ending* at step ``s`` holds the ``m`` frames ``s - m + 1 .. s`` (paper §3.1, "sliding
observation window of length m"). Before the first full window (``s < m - 1``) the missing
frames are the episode's first frame repeated (the warm-up padding), so every step has a window
and a window depends on steps ``<= s`` only. The optional prediction target of a window is the
``L`` frames ``s + 1 .. s + L`` (paper §3.2); windows whose target would run past the episode end
are dropped from training sets (``horizon > 0``).

Global progress (paper Eq. 2) is ``min(s / T_max, 1)`` with ``T_max`` a fitted constant (the
longest training episode), so it never depends on the length of the episode being scored.

Shapes::

    frame_index   (N, m)   int64, rows into the concatenated frames
    target_index  (N, L)   int64 (L = 0 for reconstruction / density models)
    step          (N,)     int64, the window's last step s within its episode
    progress      (N,)     float64 in [0, 1]
    episode       (N,)     int64, which episode the window came from
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from watchdog.core.episode import Episode
from watchdog.detectors.kernels import to_frame

_Item = TypeVar("_Item")


def window_frame_index(T: int, m: int) -> np.ndarray:
    """(T, m) frame indices of the window ending at each step, warm-up padded by frame 0."""
    s = np.arange(T)[:, None]
    return np.maximum(s - (m - 1) + np.arange(m)[None, :], 0)


def progress(steps: np.ndarray | int, t_max: int) -> np.ndarray:
    """Global episode progress ``min(s / T_max, 1)`` (paper Eq. 2), float64."""
    return np.minimum(np.asarray(steps, dtype=np.float64) / max(int(t_max), 1), 1.0)


@dataclass(frozen=True)
class WindowSet:
    """Windows over a list of episodes, as indices into their concatenated frames.

    Attributes:
        positions: (F, C, 2) float32 image-normalised positions of all frames, episodes concatenated.
        valid: (F, C) bool validity of all frames. Where it is False, ``positions`` hold the
            causal fill (:func:`~watchdog.core.episode.forward_fill`: the last valid value, zeros
            before the first); every consumer masks them with ``valid``.
        frame_index: (N, m) rows of ``positions`` that form each window.
        target_index: (N, L) rows of the L future frames (L = 0: no target).
        step: (N,) last step of each window within its episode.
        progress: (N,) global progress of each window.
        episode: (N,) episode number of each window.
    """

    positions: np.ndarray
    valid: np.ndarray
    frame_index: np.ndarray
    target_index: np.ndarray
    step: np.ndarray
    progress: np.ndarray
    episode: np.ndarray

    def __len__(self) -> int:
        return int(self.frame_index.shape[0])


def build_windows(
    episodes: Sequence[Episode],
    m: int,
    horizon: int,
    t_max: int,
    stride: int = 1,
    frame: str = "image",
    end_effector: np.ndarray | None = None,
) -> WindowSet:
    """All windows (every ``stride``-th step) of ``episodes`` that have a full ``horizon`` target.

    Args:
        episodes: Episodes of one task (same entities).
        m: Window length.
        horizon: Prediction horizon L; 0 keeps every step.
        t_max: The fitted T_max for the progress feature.
        stride: Keep every ``stride``-th window start (a cheaper epoch on long episodes).
        frame, end_effector: Coordinates of the positions (:func:`~watchdog.detectors.kernels.to_frame`).

    Returns:
        A :class:`WindowSet`; empty (N = 0) when no episode is longer than ``horizon``.
    """
    pos, val, fidx, tidx, steps, eps = [], [], [], [], [], []
    offset = 0
    for k, ep in enumerate(episodes):
        T = ep.T
        pos.append(
            to_frame(ep.normalized_positions, ep.valid, frame, end_effector).astype(np.float32)
        )
        val.append(np.asarray(ep.valid, dtype=bool))
        s = np.arange(0, T - horizon, max(int(stride), 1))
        fidx.append(window_frame_index(T, m)[s] + offset)
        tidx.append(s[:, None] + 1 + np.arange(horizon)[None, :] + offset)
        steps.append(s)
        eps.append(np.full(len(s), k))
        offset += T
    C = episodes[0].C if episodes else 0
    step = np.concatenate(steps).astype(np.int64) if steps else np.zeros(0, np.int64)
    return WindowSet(
        positions=np.concatenate(pos) if pos else np.zeros((0, C, 2), np.float32),
        valid=np.concatenate(val) if val else np.zeros((0, C), bool),
        frame_index=np.concatenate(fidx).astype(np.int64) if fidx else np.zeros((0, m), np.int64),
        target_index=(
            np.concatenate(tidx).astype(np.int64) if tidx else np.zeros((0, horizon), np.int64)
        ).reshape(len(step), horizon),
        step=step,
        progress=progress(step, t_max),
        episode=np.concatenate(eps).astype(np.int64) if eps else np.zeros(0, np.int64),
    )


def split_episodes(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded episode-level split into (train, validation) index arrays.

    At least one episode stays in training; validation is empty when ``val_fraction`` is 0 or
    there is a single episode.
    """
    order = np.random.default_rng([seed, 7]).permutation(n)
    n_val = min(round(n * val_fraction), n - 1) if val_fraction > 0 else 0
    if val_fraction > 0 and n >= 2:
        n_val = max(n_val, 1)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


class FrameRing(Generic[_Item]):
    """Rolling buffer of the last ``m`` items for the incremental streams (warm-up = first item).

    :meth:`window` returns the ``m`` most recent items, oldest first, padded at the front with
    the first item ever pushed, exactly like :func:`window_frame_index`.
    """

    def __init__(self, m: int) -> None:
        self.m = m
        self._items: deque[_Item] = deque(maxlen=m)
        self._first: _Item | None = None

    def push(self, item: _Item) -> None:
        if self._first is None:
            self._first = item
        self._items.append(item)

    def window(self) -> list[_Item]:
        assert self._first is not None, "push an item first"
        return [self._first] * (self.m - len(self._items)) + list(self._items)
