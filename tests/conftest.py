"""Shared fixtures and small test-only detectors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from watchdog.dataset import write_split
from watchdog.detector import BaseDetector
from watchdog.episode import Episode
from watchdog.synthetic import toy_dataset


class StepwiseNearestDetector(BaseDetector):
    """Test-only causal detector: distance of step t to the nearest expert at the same step index."""

    name = "test-stepwise"

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = scale

    def _fit(self, episodes: list[Episode]) -> None:
        T = max(ep.T for ep in episodes)
        padded = [
            np.concatenate(
                [ep.normalized_positions, np.repeat(ep.normalized_positions[-1:], T - ep.T, 0)]
            )
            for ep in episodes
        ]
        self.experts_ = np.stack(padded)  # (K, T, C, 2)

    def _score(self, episode: Episode) -> np.ndarray:
        t = np.minimum(np.arange(episode.T), self.experts_.shape[1] - 1)
        d = np.linalg.norm(
            self.experts_[:, t] - episode.normalized_positions[None], axis=-1
        )  # (K, T, C)
        return self.scale * d.mean(-1).min(0)

    def _state(self) -> dict[str, np.ndarray]:
        return {"experts": self.experts_}

    def _set_state(self, arrays: dict[str, np.ndarray]) -> None:
        self.experts_ = arrays["experts"]


@pytest.fixture(scope="session")
def toy_data() -> tuple[list[Episode], list[Episode]]:
    return toy_dataset(12, 6, seed=3)


def write_toy_splits(
    d: Path, n_nominal: int, n_failures: int, *, seed: int, n_train: int, n_calib: int
) -> Path:
    """A toy dataset directory: the first nominal episodes train, the next calibrate, the rest
    (with every failure) test."""
    nom, fail = toy_dataset(n_nominal, n_failures, seed=seed)
    splits = {
        "train": nom[:n_train],
        "calib": nom[n_train : n_train + n_calib],
        "test": nom[n_train + n_calib :] + fail,
    }
    for split, eps in splits.items():
        write_split(d / f"{split}.h5", eps, meta={"split": split})
    return d
