"""A user's own detector, outside the watchdog package, registered through the
``watchdog.detectors`` entry point (see ``../watchdog_demo_plugin-0.1.dist-info``).

``demo-speed`` scores step t by the largest entity displacement since step t - 1, in units of
that entity's 99th-percentile nominal displacement (0 where an entity is not valid at both
steps); causal by construction. ``noise`` > 0 adds seeded Gaussian noise to the score: the
deliberately weakened variant of the gate tests.
"""

from __future__ import annotations

import numpy as np

from watchdog.detectors.base import BaseDetector


class SpeedDetector(BaseDetector):
    name = "demo-speed"

    def __init__(self, quantile: float = 0.99, noise: float = 0.0, seed: int = 0) -> None:
        self.quantile = quantile
        self.noise = noise
        self.seed = seed

    @staticmethod
    def _steps(episode) -> tuple[np.ndarray, np.ndarray]:
        # (T, C) displacement norms and where they are defined (valid at t and t - 1)
        p, v = episode.positions, episode.valid
        d = np.zeros(v.shape)
        ok = np.zeros(v.shape, bool)
        d[1:] = np.linalg.norm(p[1:] - p[:-1], axis=-1)
        ok[1:] = v[1:] & v[:-1]
        return np.where(ok, d, 0.0), ok

    def _fit(self, episodes) -> None:
        cols = [[] for _ in self.entity_names_]
        for ep in episodes:
            d, ok = self._steps(ep)
            for c in range(d.shape[1]):
                cols[c].append(d[ok[:, c], c])
        self.scale_ = np.array(
            [
                max(float(np.quantile(np.concatenate(c), self.quantile)), 1e-6)
                if np.concatenate(c).size
                else 1.0
                for c in cols
            ]
        )

    def _score(self, episode) -> np.ndarray:
        d, _ = self._steps(episode)
        s = (d / self.scale_).max(axis=1)
        if self.noise > 0:  # step t's noise is the t-th draw: prefix-invariant, seeded
            s = s + self.noise * np.random.default_rng(self.seed).standard_normal(s.size)
        return s

    def _state(self) -> dict[str, np.ndarray]:
        return {"scale": self.scale_}

    def _set_state(self, arrays: dict[str, np.ndarray]) -> None:
        self.scale_ = arrays["scale"]
