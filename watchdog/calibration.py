"""Split-conformal threshold on per-episode maximum scores (paper §3.4, B.4).

Calibrate on scores, not on models (crepes' design): the calibrator only sees the score traces
of held-out nominal episodes. For each calibration episode i it takes ``S_max^(i) = max_t S_t``;
the threshold is the ``k = ⌈(n + 1)(1 − α)⌉``-th smallest of those n maxima (the finite-sample
conformal rank). A new nominal episode, exchangeable with the calibration ones, then has
``P(max_t S_t > η) <= α``: the false-alarm guarantee holds over the whole rollout, not one step.

If ``k > n`` no finite threshold gives the guarantee: η = +inf (never alarm) and a warning says
how many calibration episodes α needs.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import Any, Self

import numpy as np

from .errors import ConfigError, NotFittedError


def min_calibration_size(alpha: float) -> int:
    """Smallest n with ⌈(n + 1)(1 − α)⌉ <= n, i.e. n >= (1 − α) / α."""
    return math.ceil((1 - alpha) / alpha - 1e-12)


class ConformalCalibrator:
    """One-sided conformal band on episode-maximum scores.

    Args:
        alpha: Tolerated episode-level false-alarm rate, in (0, 1).

    Attributes:
        threshold_: η; a step alarms when ``score > η`` (strict, B.4.3).
        n_: Number of calibration episodes.
        rank_: The rank k used (1-based); ``k > n`` gives η = +inf.
        calibration_maxima_: (n,) sorted per-episode maxima.
    """

    def __init__(self, alpha: float = 0.05) -> None:
        self.alpha = alpha

    def fit(self, scores: Sequence[np.ndarray]) -> Self:
        """Fit on the score traces ((T_i,) arrays) of nominal calibration episodes."""
        if not 0.0 < float(self.alpha) < 1.0:
            raise ConfigError(f"alpha must be in (0, 1), got {self.alpha}")
        if len(scores) == 0:
            raise ConfigError("calibration needs at least one nominal episode, got none")
        maxima = []
        for i, s in enumerate(scores):
            s = np.asarray(s, dtype=np.float64)
            if s.ndim != 1 or s.size == 0:
                raise ConfigError(
                    f"calibration score trace {i} must be a non-empty 1-D array, got shape {s.shape}"
                )
            if not np.isfinite(s).all():
                raise ConfigError(f"calibration score trace {i} has non-finite values")
            maxima.append(s.max())
        m = np.sort(np.asarray(maxima))
        n = m.size
        k = math.ceil((n + 1) * (1 - float(self.alpha)) - 1e-12)
        self.n_ = n
        self.rank_ = k
        self.calibration_maxima_ = m
        if k > n:
            warnings.warn(
                f"alpha={self.alpha} needs at least {min_calibration_size(self.alpha)} calibration "
                f"episodes, got {n}: threshold set to +inf (no alarms)",
                stacklevel=2,
            )
            self.threshold_ = math.inf
        else:
            self.threshold_ = float(m[k - 1])
        return self

    def _check(self) -> None:
        if not hasattr(self, "threshold_"):
            raise NotFittedError(
                "ConformalCalibrator is not fitted: call fit() on calibration scores first"
            )

    def decide(self, score: np.ndarray) -> np.ndarray:
        """(T,) scores -> (T,) bool per-step decisions 1(S_t > η)."""
        self._check()
        return np.asarray(score, dtype=np.float64) > self.threshold_

    def first_alarm(self, score: np.ndarray) -> int | None:
        """Index of the first step with S_t > η, or None."""
        d = self.decide(score)
        return int(np.argmax(d)) if d.any() else None

    def to_dict(self) -> dict[str, Any]:
        self._check()
        return {
            "alpha": float(self.alpha),
            "threshold": None if math.isinf(self.threshold_) else self.threshold_,
            "n": self.n_,
            "rank": self.rank_,
            "calibration_maxima": self.calibration_maxima_.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ConformalCalibrator:
        c = cls(alpha=float(d["alpha"]))
        c.threshold_ = math.inf if d["threshold"] is None else float(d["threshold"])
        c.n_ = int(d["n"])
        c.rank_ = int(d["rank"])
        c.calibration_maxima_ = np.asarray(d["calibration_maxima"], dtype=np.float64)
        return c
