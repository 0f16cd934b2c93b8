"""LeRobot feature statistics: per episode (the episodes table's ``stats/...`` columns) and
aggregated over the dataset (``meta/stats.json``)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)


def feature_stats(x: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot feature statistics of (N, D) values: min, max, mean, std, count, q01..q99."""
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    st = {
        "min": x.min(0),
        "max": x.max(0),
        "mean": x.mean(0),
        "std": x.std(0),
        "count": np.array([len(x)]),
    }
    for q in QUANTILES:
        st[f"q{round(q * 100):02d}"] = np.quantile(x, q, axis=0)
    return st


def aggregate(parts: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Combine per-episode statistics (exact mean/std; quantiles count-weighted, as LeRobot)."""
    n = np.array([float(p["count"][0]) for p in parts])
    w = (n / n.sum()).reshape(-1, *([1] * np.ndim(parts[0]["mean"])))
    means = np.stack([p["mean"] for p in parts])
    mean = (w * means).sum(0)
    var = (w * (np.stack([p["std"] for p in parts]) ** 2 + (means - mean) ** 2)).sum(0)
    out = {
        "min": np.min(np.stack([p["min"] for p in parts]), 0),
        "max": np.max(np.stack([p["max"] for p in parts]), 0),
        "mean": mean,
        "std": np.sqrt(var),
        "count": np.array([int(n.sum())]),
    }
    for key in parts[0]:
        if key.startswith("q"):
            out[key] = (w * np.stack([p[key] for p in parts])).sum(0)
    return out


def index_stats(
    T: int, fps: float, episode_index: int, start: int, task_index: int
) -> dict[str, dict[str, np.ndarray]]:
    """Statistics of the index columns of one episode of ``T`` frames whose first frame is
    the dataset's frame ``start``."""
    ts = np.arange(T) / fps
    return {
        "timestamp": feature_stats(ts.astype(np.float32)),
        "frame_index": feature_stats(np.arange(T)),
        "episode_index": feature_stats(np.full(T, episode_index)),
        "index": feature_stats(np.arange(start, start + T)),
        "task_index": feature_stats(np.full(T, task_index)),
    }


def write_stats(f: Path, per_episode: Sequence[Mapping[str, Mapping[str, np.ndarray]]]) -> None:
    """``meta/stats.json``: every feature's statistics aggregated over the episodes that have
    them (features in the order they first appear)."""
    parts: dict[str, list[Mapping[str, np.ndarray]]] = {}
    for ep_stats in per_episode:
        for key, st in ep_stats.items():
            parts.setdefault(key, []).append(st)
    stats = {k: {n: v.tolist() for n, v in aggregate(p).items()} for k, p in parts.items()}
    f.write_text(json.dumps(stats, indent=4) + "\n")
