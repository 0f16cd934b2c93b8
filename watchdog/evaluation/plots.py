"""Matplotlib figures of a benchmark (Agg backend, PNG files)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.episode import Episode
from watchdog.evaluation.metrics import pr_curve
from watchdog.io.atomic import atomic_path


def _save(fig: Any, path: Any, dpi: int) -> None:
    """``fig.savefig`` through the one atomic writer (the temporary name keeps the suffix,
    from which matplotlib picks the format)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)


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
    _save(fig, path, 110)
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
    _save(fig, path, 110)
    plt.close(fig)


def episode_outcomes(path: Path, records: Sequence[dict[str, Any]], alpha: float) -> None:
    """Per detector: how its failure episodes end (detected / early alarm / missed, stacked)
    and its nominal and benign false-alarm rates against α (definitions: watchdog.evaluation.metrics)."""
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
    _save(fig, path, 110)
    plt.close(fig)


def score_trace(
    path: Path,
    episode: Episode,
    score: np.ndarray,
    threshold: float,
    detector: str,
    ylabel: str = "failure score",
) -> None:
    """Score (or a calibrator's statistic W) vs time with the CP threshold and the injection
    onset (paper Fig. 3)."""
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
    ax.set(xlabel="time [s]", ylabel=ylabel, title=f"{episode.failure}: {episode.episode_id}")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    _save(fig, path, 110)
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
    _save(fig, path, 110)
    plt.close(fig)


#: Colours of the controller phases (watchdog.calibration.conformal.PHASE_EVENTS), stable across panels.
PHASE_COLOURS = {
    "start": "tab:gray",
    "reach": "tab:blue",
    "carry": "tab:green",
    "carry_empty": "tab:olive",
    "release": "tab:orange",
    "dropped": "tab:red",
    "done": "tab:purple",
    "unknown": "black",
}


def calibration_maxima(path: Path, peaks: dict[str, dict[str, dict[str, Any]]]) -> None:
    """Where each calibrated threshold comes from (issue 16, item 1).

    One panel per detector (row) and operating point (column): each calibration episode's
    maximum statistic against its progress (step of the maximum / (T − 1)), coloured by the
    controller phase at that step; the dashed line is η, and the maxima at or above it
    (the ones that set it) are ringed.

    Args:
        peaks: ``{detector: {point label: {"threshold", "episodes": [calibration_peaks
            records]}}}`` (``results.json``'s ``calibration_peaks``).
    """
    plt = _plt()
    dets = list(peaks)
    cols = max((len(v) for v in peaks.values()), default=1)
    fig, axes = plt.subplots(
        max(1, len(dets)),
        cols,
        figsize=(3.6 * cols, 2.6 * max(1, len(dets))),
        squeeze=False,
    )
    seen: dict[str, Any] = {}
    for r, det in enumerate(dets):
        for c in range(cols):
            ax = axes[r][c]
            items = list(peaks[det].items())
            if c >= len(items):
                ax.axis("off")
                continue
            label, entry = items[c]
            eps = entry["episodes"]
            x = np.array([e["progress"] for e in eps], dtype=float)
            y = np.array([e["value"] for e in eps], dtype=float)
            phases = [str(e["phase"]) for e in eps]
            for ph in dict.fromkeys(phases):
                m = np.array([p == ph for p in phases])
                h = ax.scatter(x[m], y[m], s=18, color=PHASE_COLOURS.get(ph, "black"), label=ph)
                seen.setdefault(ph, h)
            top = np.array([bool(e["sets_threshold"]) for e in eps])
            ax.scatter(x[top], y[top], s=70, facecolors="none", edgecolors="red", lw=1)
            thr = entry.get("threshold")
            if thr is not None:
                ax.axhline(thr, color="red", ls="--", lw=1)
            ax.set_title(label, fontsize=8)
            ax.set_xlim(-0.02, 1.02)
            if r == len(dets) - 1:
                ax.set_xlabel("progress of the maximum (step / (T − 1))", fontsize=8)
            if c == 0:
                ax.set_ylabel("episode max statistic", fontsize=8)
            ax.tick_params(labelsize=7)
    fig.suptitle(
        "Calibration maxima by controller phase (red: η and the maxima that set it)", fontsize=9
    )
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="lower center", ncol=len(seen), fontsize=8)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    _save(fig, path, 100)
    plt.close(fig)


def alpha_sweep(
    path: Path, sweeps: dict[str, dict[str, list[dict[str, Any]]]], alpha: float
) -> None:
    """Operating characteristic as α sweeps (issue 16, item 5).

    Left: episode detection rate against the nominal false-alarm rate; right: median
    detection delay against it. One line per detector and operating point, through the α
    grid in order (``results.json``'s ``alpha_sweep`` holds α of each point); the
    benchmark's α is ringed.
    """
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 5.5))
    styles, markers = ("-", "--", ":", "-."), ("o", "s", "^", "v", "D", "P", "X", "*")
    rules: dict[str, dict[str, Any]] = {}  # the rule part of each label -> its line style
    handles = []
    for d, (det, by_point) in enumerate(sweeps.items()):
        colour = f"C{d % 10}"  # one colour per detector, one style per operating point
        handles.append(plt.Line2D([], [], color=colour, lw=2, label=det))
        for p, (label, rows) in enumerate(by_point.items()):
            rule = label[len(det) :].strip(" []") or "max, k=1"
            style = rules.setdefault(
                rule, {"ls": styles[p % len(styles)], "marker": markers[p % len(markers)]}
            )
            far = np.array([_num(r["nominal_false_alarm_rate"]) for r in rows])
            dr = np.array([_num(r["detection_rate"]) for r in rows])
            delay = np.array([_num(r["median_delay_s"]) for r in rows])
            ax1.plot(far, dr, lw=1.1, ms=3, color=colour, **style)
            ax2.plot(far, delay, lw=1.1, ms=3, color=colour, **style)
            for i in [i for i, r in enumerate(rows) if abs(r["alpha"] - alpha) < 1e-12]:
                ax1.plot(far[i], dr[i], "o", ms=9, mfc="none", color=colour)
                ax2.plot(far[i], delay[i], "o", ms=9, mfc="none", color=colour)
    handles += [plt.Line2D([], [], color="k", ms=4, label=r, **st) for r, st in rules.items()]
    ax1.set(
        xlabel="nominal false-alarm rate",
        ylabel="episode detection rate",
        xlim=(-0.02, 1.02),
        ylim=(-0.02, 1.02),
        title="Detection vs false alarms as α sweeps",
    )
    ax2.set(
        xlabel="nominal false-alarm rate",
        ylabel="median delay [s]",
        xlim=(-0.02, 1.02),
        title=f"Delay vs false alarms (ring: α = {alpha})",
    )
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 6), fontsize=7)
    rows_of_legend = math.ceil(len(handles) / 6)
    fig.tight_layout(rect=(0, 0.06 * rows_of_legend, 1, 1))
    _save(fig, path, 100)
    plt.close(fig)


def _num(v: Any) -> float:
    return float("nan") if v is None else float(v)
