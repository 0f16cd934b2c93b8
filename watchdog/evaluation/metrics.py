"""Step-level and episode-level metrics of paper C.3.

Step level, from continuous scores: AUPR (average precision, scikit-learn's definition) and the
maximum MCC over all thresholds (one sort, then cumulative counts). Step level, from the
conformal decisions: TPR, TNR and MCC.

Episode level, from the decisions (``score > η``). Every episode has one outcome, fixed by its
first alarm:

- a **nominal** episode (no failure, no benign variation) or a **benign** episode (no failure,
  at least one benign variation) is *false-alarmed* when it alarms at any step;
- a **failure** episode is *detected* when its first alarm comes at or after the onset, *early*
  when its first alarm comes before the onset (that alarm would have safe-stopped a robot that
  had not failed yet, so it is a false alarm, not a detection, and records no delay), and
  *missed* when it never alarms.

The record's ``episode`` block holds:

- ``detection_rate`` = detected / failure episodes;
- ``early_alarm_rate`` = early / failure episodes;
- ``miss_rate`` = missed / failure episodes (the three sum to 1);
- ``nominal_false_alarm_rate`` = false-alarmed nominal / nominal episodes. This is the rate the
  conformal threshold bounds by α (§3.4, B.4): only nominal test episodes are exchangeable
  with the nominal calibration episodes;
- ``benign_false_alarm_rate`` = false-alarmed benign / benign episodes (no guarantee: a benign
  variation shifts the distribution away from the calibration data);
- ``false_alarm_rate`` = (false-alarmed nominal + false-alarmed benign + early failure
  episodes) / (nominal + benign + failure episodes whose onset is after step 0). Every episode
  that had at least one step before any failure had the chance to raise a false alarm, so it
  is counted; a failure episode with onset 0 has no such step and is left out of this rate;
- ``median_delay_s``, ``p90_delay_s``: (first alarm − onset) / fps over detected episodes;
- ``n_failure``, ``n_nominal``, ``n_benign``: the episode counts behind the rates.

A rate with an empty denominator is NaN (``null`` in JSON, "–" in tables).

Per failure mode, metrics use that mode's episodes together with every nominal and benign test
episode, so each mode's row has the same negatives (and the same nominal and benign FARs); its
``false_alarm_rate`` adds that mode's early alarms. Per benign variation, metrics use the
episodes under that variation (``"none"``: the plain nominal ones).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from watchdog.core.episode import NOMINAL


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


def episode_outcome(onset: int | None, first_alarm: int | None, benign: bool = False) -> str:
    """The outcome of one episode (module docstring): ``"detected"``, ``"early"`` or
    ``"missed"`` for a failure episode; ``"nominal_alarm"``, ``"nominal_quiet"``,
    ``"benign_alarm"`` or ``"benign_quiet"`` for an episode without failure."""
    if onset is None:
        return ("benign" if benign else "nominal") + ("_quiet" if first_alarm is None else "_alarm")
    if first_alarm is None:
        return "missed"
    return "early" if first_alarm < onset else "detected"


def episode_metrics(
    onsets: Sequence[int | None],
    first_alarms: Sequence[int | None],
    fps: Sequence[float],
    benign: Sequence[bool] | None = None,
) -> dict[str, float]:
    """Episode outcome rates and delays (seconds), as defined in the module docstring.

    Args:
        onsets: Failure onset step per episode, None for an episode without failure.
        first_alarms: First alarming step per episode, None when it never alarms.
        fps: Frames per second per episode (for the delays).
        benign: Per episode, whether it runs under a benign variation; it only matters for
            episodes without failure. None: every such episode is plain nominal.
    """
    flags = [False] * len(onsets) if benign is None else list(benign)
    rows = list(zip(onsets, first_alarms, fps, flags, strict=True))
    outcomes = [episode_outcome(o, a, b) for o, a, _, b in rows]
    c = Counter(outcomes)
    n_fail = c["detected"] + c["early"] + c["missed"]
    n_nom = c["nominal_alarm"] + c["nominal_quiet"]
    n_ben = c["benign_alarm"] + c["benign_quiet"]
    # every episode with a step before any failure could raise a false alarm; onset 0 cannot
    chances = n_nom + n_ben + sum(o is not None and o > 0 for o in onsets)
    delays = np.array(
        [
            (a - o) / f
            for (o, a, f, _), k in zip(rows, outcomes, strict=True)
            if k == "detected" and o is not None and a is not None  # "detected" implies both
        ]
    )
    return {
        "detection_rate": _rate(c["detected"], n_fail),
        "early_alarm_rate": _rate(c["early"], n_fail),
        "miss_rate": _rate(c["missed"], n_fail),
        "false_alarm_rate": _rate(c["nominal_alarm"] + c["benign_alarm"] + c["early"], chances),
        "nominal_false_alarm_rate": _rate(c["nominal_alarm"], n_nom),
        "benign_false_alarm_rate": _rate(c["benign_alarm"], n_ben),
        "median_delay_s": float(np.median(delays)) if delays.size else float("nan"),
        "p90_delay_s": float(np.percentile(delays, 90)) if delays.size else float("nan"),
        "n_failure": n_fail,
        "n_nominal": n_nom,
        "n_benign": n_ben,
    }


def _rate(k: int, n: int) -> float:
    return k / n if n else float("nan")


def evaluate_scores(
    episodes: Sequence[Any],
    scores: Sequence[np.ndarray],
    threshold: float,
    decisions: Sequence[np.ndarray] | None = None,
) -> dict[str, Any]:
    """Overall, per-failure and per-benign metrics for scored episodes.

    Args:
        episodes: Episodes (anything with ``labels``, ``onset_step``, ``failure``, ``benign``, ``fps``).
        scores: (T_i,) score per episode (AUPR and max-MCC rank these).
        threshold: Conformal η; decisions are ``score > η`` unless ``decisions`` is given.
        decisions: (T_i,) bool alarms per episode, e.g. a calibrator's banded or persistent
            rule (``ConformalCalibrator.decide``); TPR/TNR/MCC and the episode outcomes use
            them, AUPR and max-MCC still rank the raw scores.

    Returns:
        ``{"step": {...}, "episode": {...}, "per_failure": {mode: {"step", "episode"}},
        "per_benign": {variation: {"step", "episode"}}}``.
    """
    if decisions is None:
        decisions = [np.asarray(s) > threshold for s in scores]
    decisions = [np.asarray(d, dtype=bool) for d in decisions]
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
                [bool(episodes[i].benign) for i in idx],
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
