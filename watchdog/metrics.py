"""Step-level and episode-level metrics of paper C.3.

Step level, from continuous scores: AUPR (average precision, scikit-learn's definition) and the
maximum MCC over all thresholds (one sort, then cumulative counts). Step level, from the
conformal decisions: TPR, TNR and MCC.

Episode level, from the decisions: the detection rate on failure episodes, the false-alarm rate
on nominal and benign episodes, and the detection delay in seconds. A failure episode counts as
detected when its first alarm comes at or after the onset; a first alarm before the onset would
have safe-stopped a robot that had not failed yet, so it counts as an early (false) alarm
instead, and no delay is recorded for it.

Per failure mode, metrics use that mode's episodes together with every nominal and benign test
episode, so each mode's row has the same negatives.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .episode import NOMINAL


def _sorted_counts(y: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative (TP, FP) when predicting positive for score >= each distinct threshold."""
    order = np.argsort(-s, kind="mergesort")
    s, y = s[order], y[order]
    last = np.r_[np.nonzero(np.diff(s))[0], s.size - 1]  # last index of each distinct score
    tp = np.cumsum(y)[last].astype(np.float64)
    fp = (last + 1) - tp
    return tp, fp


def average_precision(labels: np.ndarray, scores: np.ndarray) -> float:
    """AP = Σ_n (R_n − R_{n−1}) P_n over distinct thresholds; NaN if there is no positive."""
    y = np.asarray(labels).astype(bool).ravel()
    s = np.asarray(scores, dtype=np.float64).ravel()
    P = int(y.sum())
    if P == 0:
        return float("nan")
    tp, fp = _sorted_counts(y, s)
    precision = tp / (tp + fp)
    recall = tp / P
    return float(np.sum(np.diff(np.r_[0.0, recall]) * precision))


def _mcc(tp: np.ndarray, fp: np.ndarray, fn: np.ndarray, tn: np.ndarray) -> np.ndarray:
    num = tp * tn - fp * fn
    den = np.sqrt((tp + fp) * (tp + fn) * (tn + fp) * (tn + fn))
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


def max_mcc(labels: np.ndarray, scores: np.ndarray) -> float:
    """Maximum MCC over every threshold (``score >= thr`` is positive); 0 for a constant guess."""
    y = np.asarray(labels).astype(bool).ravel()
    s = np.asarray(scores, dtype=np.float64).ravel()
    P, N = int(y.sum()), int((~y).sum())
    if P == 0 or N == 0:
        return 0.0
    tp, fp = _sorted_counts(y, s)
    m = _mcc(tp, fp, P - tp, N - fp)
    return float(max(0.0, m.max()))


def binary_metrics(labels: np.ndarray, decisions: np.ndarray) -> dict[str, float]:
    """TPR, TNR and MCC of binary decisions (NaN rates when a class is absent)."""
    y = np.asarray(labels).astype(bool).ravel()
    d = np.asarray(decisions).astype(bool).ravel()
    tp = float((y & d).sum())
    tn = float((~y & ~d).sum())
    fp = float((~y & d).sum())
    fn = float((y & ~d).sum())
    return {
        "tpr": tp / (tp + fn) if tp + fn else float("nan"),
        "tnr": tn / (tn + fp) if tn + fp else float("nan"),
        "mcc": float(_mcc(np.array(tp), np.array(fp), np.array(fn), np.array(tn))),
    }


def step_metrics(
    labels: Sequence[np.ndarray], scores: Sequence[np.ndarray], decisions: Sequence[np.ndarray]
) -> dict[str, float]:
    """Pooled step-level metrics over episodes."""
    y = np.concatenate([np.asarray(v) for v in labels])
    s = np.concatenate([np.asarray(v) for v in scores])
    d = np.concatenate([np.asarray(v) for v in decisions])
    return {"aupr": average_precision(y, s), "max_mcc": max_mcc(y, s), **binary_metrics(y, d)}


def episode_metrics(
    onsets: Sequence[int | None], first_alarms: Sequence[int | None], fps: Sequence[float]
) -> dict[str, float]:
    """Detection rate, false-alarm rate and delay statistics (seconds)."""
    detected, delays, n_fail, n_ok, false_alarms = 0, [], 0, 0, 0
    for onset, alarm, f in zip(onsets, first_alarms, fps, strict=True):
        if onset is None:
            n_ok += 1
            false_alarms += alarm is not None
        else:
            n_fail += 1
            if alarm is not None and alarm >= onset:
                detected += 1
                delays.append((alarm - onset) / f)
    d = np.asarray(delays)
    return {
        "detection_rate": detected / n_fail if n_fail else float("nan"),
        "false_alarm_rate": false_alarms / n_ok if n_ok else float("nan"),
        "median_delay_s": float(np.median(d)) if d.size else float("nan"),
        "p90_delay_s": float(np.percentile(d, 90)) if d.size else float("nan"),
        "n_failure": n_fail,
        "n_nominal": n_ok,
    }


def evaluate_scores(
    episodes: Sequence[Any], scores: Sequence[np.ndarray], threshold: float
) -> dict[str, Any]:
    """Overall, per-failure and per-benign metrics for scored episodes.

    Args:
        episodes: Episodes (anything with ``labels``, ``onset_step``, ``failure``, ``benign``, ``fps``).
        scores: (T_i,) score per episode.
        threshold: Conformal η; decisions are ``score > η``.

    Returns:
        ``{"step": {...}, "episode": {...}, "per_failure": {mode: {"step", "episode"}},
        "per_benign": {variation: {"step", "episode"}}}``.
    """
    decisions = [np.asarray(s) > threshold for s in scores]
    first = [int(np.argmax(d)) if d.any() else None for d in decisions]

    def block(idx: list[int]) -> dict[str, Any]:
        return {
            "step": step_metrics(
                [episodes[i].labels for i in idx],
                [scores[i] for i in idx],
                [decisions[i] for i in idx],
            ),
            "episode": episode_metrics(
                [episodes[i].onset_step for i in idx],
                [first[i] for i in idx],
                [episodes[i].fps for i in idx],
            ),
        }

    everything = list(range(len(episodes)))
    negatives = [i for i in everything if episodes[i].onset_step is None]
    modes = sorted({ep.failure for ep in episodes if ep.onset_step is not None})
    per_failure = {
        m: block(sorted([i for i in everything if episodes[i].failure == m] + negatives))
        for m in modes
    }
    benign = sorted({b for i in negatives for b in episodes[i].benign})
    per_benign = {b: block([i for i in negatives if b in episodes[i].benign]) for b in benign}
    plain = [i for i in negatives if not episodes[i].benign and episodes[i].failure == NOMINAL]
    if plain and benign:
        per_benign["none"] = block(plain)
    return {**block(everything), "per_failure": per_failure, "per_benign": per_benign}


def pr_curve(labels: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(precision, recall) at each distinct threshold, from the highest score down."""
    y = np.asarray(labels).astype(bool).ravel()
    s = np.asarray(scores, dtype=np.float64).ravel()
    P = max(int(y.sum()), 1)
    tp, fp = _sorted_counts(y, s)
    return np.r_[1.0, tp / (tp + fp)], np.r_[0.0, tp / P]
