"""Matplotlib figures of a benchmark (Agg backend, PNG files)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .episode import Episode
from .metrics import pr_curve


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def pr_curves(
    path: Path, curves: dict[str, tuple[np.ndarray, np.ndarray]], aupr: dict[str, float]
) -> None:
    """Step-level precision-recall curve per detector."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    for name, (labels, scores) in curves.items():
        p, r = pr_curve(labels, scores)
        ax.step(r, p, where="post", label=f"{name} (AP {aupr[name]:.2f})")
    ax.set(
        xlabel="recall",
        ylabel="precision",
        xlim=(0, 1),
        ylim=(0, 1.02),
        title="Step-level PR curves",
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def metric_bars(path: Path, records: Sequence[dict[str, Any]]) -> None:
    """AUPR and max-MCC per detector (paper Fig. 4)."""
    plt = _plt()
    names = [r["detector"] for r in records]
    aupr = [r["step"]["aupr"] or 0.0 for r in records]
    mcc = [r["step"]["max_mcc"] or 0.0 for r in records]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(5.0, 0.9 * len(names) + 2), 4))
    ax.bar(x - 0.2, aupr, 0.4, label="AUPR")
    ax.bar(x + 0.2, mcc, 0.4, label="max MCC")
    best = int(np.argmax(aupr)) if aupr else 0
    ax.annotate(
        "★", (x[best] - 0.2, aupr[best]), ha="center", va="bottom", color="purple", fontsize=14
    )
    ax.set_xticks(x, names, rotation=30, ha="right")
    ax.set(ylim=(0, 1.05), title="Threshold-independent performance")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def episode_outcomes(path: Path, records: Sequence[dict[str, Any]], alpha: float) -> None:
    """Per detector: how its failure episodes end (detected / early alarm / missed, stacked)
    and its nominal and benign false-alarm rates against α (definitions: watchdog.metrics)."""
    plt = _plt()

    def get(r: dict[str, Any], k: str) -> float:
        v = r["episode"].get(k)
        return float("nan") if v is None else float(v)

    names = [r["detector"] for r in records]
    x = np.arange(len(names))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(max(8.0, 1.4 * len(names) + 4), 4))
    bottom = np.zeros(len(names))
    for key, lab, colour in (
        ("detection_rate", "detected", "tab:green"),
        ("early_alarm_rate", "early alarm", "tab:orange"),
        ("miss_rate", "missed", "tab:gray"),
    ):
        h = np.nan_to_num([get(r, key) for r in records])  # NaN: no failure episode
        ax1.bar(x, h, 0.6, bottom=bottom, label=lab, color=colour)
        bottom += h
    ax1.set(ylim=(0, 1.3), ylabel="fraction of failure episodes", title="Failure episodes")
    for dx, lab in ((-0.2, "nominal"), (0.2, "benign")):
        h = np.array([get(r, f"{lab}_false_alarm_rate") for r in records])
        bars = ax2.bar(x + dx, np.nan_to_num(h), 0.4, label=lab)
        ax2.bar_label(bars, ["–" if v != v else f"{v:.2f}" for v in h], fontsize=7)
    ax2.axhline(alpha, color="red", ls="--", lw=1, label=f"α = {alpha}")
    ax2.set(ylim=(0, 1.3), ylabel="fraction of episodes with an alarm", title="False alarms")
    for ax in (ax1, ax2):
        ax.set_xticks(x, names, rotation=30, ha="right")
        ax.set_yticks(np.linspace(0, 1, 6))  # headroom above 1 is for the legend
        ax.legend(fontsize=8, ncol=3, loc="upper center")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def score_trace(
    path: Path, episode: Episode, score: np.ndarray, threshold: float, detector: str
) -> None:
    """Score vs time with the CP threshold and the injection onset (paper Fig. 3)."""
    plt = _plt()
    t = np.arange(episode.T) / episode.fps
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.plot(t, score, lw=1.4, label=f"{detector} score")
    if np.isfinite(threshold):
        ax.axhline(threshold, color="red", ls="--", lw=1, label="CP threshold η")
        above = np.nonzero(score > threshold)[0]
        if above.size:
            ax.axvline(t[above[0]], color="red", lw=0.8, alpha=0.6)
            early = episode.onset_step is not None and above[0] < episode.onset_step
            ax.plot(
                t[above[0]],
                score[above[0]],
                "rv",
                label="first alarm (early: a false alarm)" if early else "first alarm",
            )
    if episode.onset_step is not None:
        ax.axvline(
            episode.onset_step / episode.fps, color="k", ls=":", lw=1.2, label="injection onset"
        )
    ax.set(
        xlabel="time [s]", ylabel="failure score", title=f"{episode.failure}: {episode.episode_id}"
    )
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def few_shot_curve(path: Path, curve: dict[str, dict[int, list[float]]]) -> None:
    """Max-MCC against the number of demonstrations, mean ± std over draws (paper Fig. 8)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for name, by_size in curve.items():
        sizes = sorted(by_size)
        m = np.array([np.mean(by_size[s]) for s in sizes])
        sd = np.array([np.std(by_size[s]) for s in sizes])
        ax.plot(sizes, m, marker="o", label=name)
        ax.fill_between(sizes, m - sd, m + sd, alpha=0.2)
    ax.set(
        xlabel="training demonstrations",
        ylabel="max MCC",
        title="Few-shot behaviour",
        ylim=(0, 1.02),
    )
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
