"""fit -> calibrate -> evaluate, shared by the CLI, the benchmark and the demo."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from watchdog.calibration.conformal import ConformalCalibrator, conformal_rank, min_calibration_size
from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, DatasetError, WatchdogError
from watchdog.core.params import CalibrationRecord, validate
from watchdog.detectors.base import Detector
from watchdog.detectors.fusion import reference_scores
from watchdog.detectors.registry import load_detector
from watchdog.evaluation.localisation import evaluate_localisation
from watchdog.evaluation.metrics import episode_metrics, evaluate_scores
from watchdog.io.atomic import atomic_write_bytes, atomic_write_json, read_json

CALIBRATION_FILE = "calibration.json"


def score_all(
    detector: Detector, episodes: Sequence[Episode], desc: str | None = None
) -> list[np.ndarray]:
    """Score each episode, with a progress bar on stderr when ``desc`` is given."""
    it = tqdm(
        episodes, desc=desc, leave=False, disable=True if desc is None else None
    )  # None: off when not a TTY
    return [detector.score(ep) for ep in it]


def recommended_calibration_size(alpha: float, above: int = 2) -> int:
    """Smallest n whose conformal threshold leaves ``above`` calibration maxima above it.

    With ``n = min_calibration_size(alpha)`` the rank ⌈(n + 1)(1 − α)⌉ is n, so η is the
    largest calibration maximum: one nominal spike sets it and the realised false-alarm rate
    varies most from one calibration draw to the next. Asking that ``above`` maxima exceed η
    (``n − k >= above``, about ``n >= (above + 1) / α − 1``) makes η an order statistic
    inside the sample (α = 0.1: n = 29; α = 0.05: n = 59).
    """
    n = max(1, min_calibration_size(alpha))
    while n - conformal_rank(n, alpha) < above:
        n += 1
    return n


#: Operating points of ``watchdog benchmark``: every band × every persistence k; the first
#: pair (the paper's flat band, k = 1) gives the per-detector tables.
DEFAULT_BANDS = ("max", "progress")
DEFAULT_PERSIST = (1, 3)

#: K of the out-of-fold reference traces behind ``band="progress"`` (K refits of the detector).
REFERENCE_FOLDS = 3


def common_fps(episodes: Sequence[Episode]) -> float | None:
    """The frame rate shared by ``episodes`` (None when they mix rates)."""
    rates = {float(ep.fps) for ep in episodes}
    return rates.pop() if len(rates) == 1 else None


def check_rule(
    alpha: float, band: str = "max", persist: int = 1, persist_window: int | None = None
) -> ConformalCalibrator:
    """An unfitted calibrator of this rule; a bad value raises one ConfigError line."""
    cal = ConformalCalibrator(alpha, band=band, persist=persist, persist_window=persist_window)  # type: ignore[arg-type]
    cal._check_params()
    return cal


def reference_traces(
    detector: Detector,
    train: Sequence[Episode],
    n_folds: int = REFERENCE_FOLDS,
    calibration: Sequence[Episode] | None = None,
) -> tuple[list[np.ndarray], str]:
    """Nominal reference traces for ``band="progress"`` and a line saying where they came from.

    They are the training split's **out-of-fold** scores (:func:`watchdog.detectors.fusion.reference_scores`):
    a fusion detector reuses the out-of-fold traces it kept from ``fit``; any other detector
    is refitted K times, each clone on K − 1 folds scoring the held-out one. Not in-sample
    scores: a detector scored on its own training episodes is optimistic (TPC's nearest expert
    is the episode itself, score ~0), which would put the band far below a new nominal
    episode's scores. The guarantee does not depend on this choice: the training split is
    disjoint from the calibration split, so the band is fixed before the calibration traces are
    looked at, and a calibration episode's maximum standardised statistic stays exchangeable
    with a new nominal episode's (``watchdog.calibration.conformal``); the choice only sets how well the
    band follows the episode, i.e. the power. ``calibration`` (the calibration episodes, when
    given) is checked to share no episode with ``train``: a shared one would void the bound.
    """
    train = list(train)
    if calibration is not None:
        shared = sorted({ep.episode_id for ep in train} & {ep.episode_id for ep in calibration})
        if shared:
            raise ConfigError(
                f"band='progress': the reference episodes include calibration episodes "
                f"{shared[:3]}; use the training split (--reference-data), never calib"
            )
    bad = [ep.episode_id for ep in train if ep.is_failure]
    if bad:
        raise DatasetError(f"reference episodes must be nominal; failures found: {bad[:3]}")
    stored = getattr(detector, "oof_scores_", None)
    traces = reference_scores(detector, train, n_folds)
    if stored is not None and len(stored) == len(train):
        return traces, f"the fusion's stored out-of-fold traces of {len(train)} training episodes"
    return traces, f"out-of-fold scores of {len(train)} training episodes ({n_folds} folds)"


def calibrate(
    detector: Detector,
    episodes: Sequence[Episode],
    alpha: float = 0.05,
    *,
    band: str = "max",
    persist: int = 1,
    persist_window: int | None = None,
    reference: Sequence[np.ndarray] | None = None,
    scores: Sequence[np.ndarray] | None = None,
) -> ConformalCalibrator:
    """Conformal calibrator fitted on the detector's scores of nominal ``episodes``.

    Args:
        detector: A fitted detector.
        episodes: Nominal calibration episodes (never the training or reference ones).
        alpha: Episode false-alarm rate.
        band: ``"max"`` (the paper's flat threshold) or ``"progress"`` (needs ``reference``).
        persist: k steps above the band an alarm needs.
        persist_window: n >= k (k of the last n steps); None: k consecutive.
        reference: Nominal traces other than the calibration split (:func:`reference_traces`).
        scores: The detector's scores of ``episodes`` when already computed (not rescored).
    """
    bad = [ep.episode_id for ep in episodes if ep.is_failure]
    if bad:
        raise DatasetError(f"calibration episodes must be nominal; failures found: {bad[:3]}")
    cal = check_rule(alpha, band, persist, persist_window)  # fails before any scoring
    if band == "progress" and reference is None:
        raise ConfigError(
            "band='progress' needs nominal reference traces other than the calibration split "
            "(the training split's out-of-fold scores, pipeline.reference_traces)"
        )
    fps = common_fps(episodes)
    if band == "progress" and fps is None:
        raise DatasetError("band='progress': the calibration episodes mix frame rates")
    if scores is None:
        scores = score_all(detector, episodes, "calibrate")
    return cal.fit(scores, reference_scores=reference, fps=fps)


def save_calibration(
    model_dir: str | os.PathLike[str],
    calibrator: ConformalCalibrator,
    reference: str | None = None,
    name: str = CALIBRATION_FILE,
) -> None:
    """Write ``MODEL/calibration.json`` (band and persistence included); ``reference`` says where
    a ``band="progress"`` reference came from (kept as an extra field)."""
    record = calibrator.to_dict()
    if reference is not None:
        record["reference"] = reference
    atomic_write_json(Path(model_dir) / name, record)


def load_model(
    model_dir: str | os.PathLike[str],
) -> tuple[Detector, ConformalCalibrator | None]:
    """A saved detector and its calibration (None if not calibrated yet)."""
    det = load_detector(model_dir)
    f = Path(model_dir) / CALIBRATION_FILE
    if not f.is_file():
        return det, None
    return det, read_calibration(f)


def read_calibration(path: str | os.PathLike[str]) -> ConformalCalibrator:
    """The calibrator saved in ``path``; any malformed file raises one DatasetError line.

    Field types are checked against :class:`~watchdog.core.params.CalibrationRecord` (fields a newer
    writer adds are kept for ``from_dict``), values by ``ConformalCalibrator.from_dict``.
    """
    f = Path(path)
    d = validate(
        CalibrationRecord, read_json(f), str(f), what="field", allow_extra=True, error=DatasetError
    )
    try:
        return ConformalCalibrator.from_dict(d)
    except (WatchdogError, TypeError, ValueError, KeyError, IndexError) as exc:
        raise DatasetError(f"{f}: invalid calibration ({exc})") from None


def operating_point(calibrator: ConformalCalibrator) -> dict[str, Any]:
    """The calibration rule of a record: α, η, band, persistence (k of the last n)."""
    return {
        "alpha": float(calibrator.alpha),
        "threshold": None if math.isinf(calibrator.threshold_) else calibrator.threshold_,
        "band": calibrator.band,
        "persist": int(calibrator.persist),
        "persist_window": calibrator.effective_window,
    }


def alarms(
    calibrator: ConformalCalibrator, episodes: Sequence[Episode], scores: Sequence[np.ndarray]
) -> list[np.ndarray]:
    """(T_i,) bool decisions of the calibrator's rule (band, persistence) per episode."""
    return [calibrator.decide(s, ep.fps) for ep, s in zip(episodes, scores, strict=True)]


def evaluate_at(
    calibrator: ConformalCalibrator, episodes: Sequence[Episode], scores: Sequence[np.ndarray]
) -> dict[str, Any]:
    """Step and episode metrics of already computed scores under one calibrated rule.

    AUPR and max-MCC rank the raw scores; TPR/TNR/MCC and the episode outcomes use the
    calibrator's decisions (``W_t > η``, equal to ``score > η`` for band="max", persist=1).
    """
    return {
        **operating_point(calibrator),
        "n_test": len(episodes),
        **evaluate_scores(
            episodes, scores, calibrator.threshold_, alarms(calibrator, episodes, scores)
        ),
    }


def evaluate(
    detector: Detector,
    calibrator: ConformalCalibrator,
    episodes: Sequence[Episode],
    scores: Sequence[np.ndarray] | None = None,
) -> tuple[dict[str, Any], list[np.ndarray]]:
    """The evaluate record (spine schema) and the per-episode scores (``scores``: not rescored)."""
    if scores is None:
        scores = score_all(detector, episodes, f"evaluate {detector.name}")
    scores = list(scores)
    record = {
        "detector": detector.name,
        "task": detector.task_,
        **evaluate_at(calibrator, episodes, scores),
    }
    # Failure localisation (issue #22): top-1/top-2 at the calibrated first alarms, end
    # effectors unranked; None for a detector that does not attribute.
    loc = evaluate_localisation(detector, calibrator, episodes, scores)
    record["localisation"] = loc
    for mode, block in record["per_failure"].items():  # per-mode rows of the tables
        block["localisation"] = None if loc is None else loc["per_failure"].get(mode)
    return record, scores


#: α grid of the operating characteristic (:func:`alpha_sweep`), from strict to lenient.
ALPHA_GRID = (0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)


def alpha_sweep(
    calibrator: ConformalCalibrator,
    episodes: Sequence[Episode],
    scores: Sequence[np.ndarray],
    alphas: Sequence[float] = ALPHA_GRID,
) -> list[dict[str, Any]]:
    """Episode outcomes as α sweeps, on fixed scores (issue 16, item 5: the curve a user picks
    an operating point from).

    The band and persistence transform does not depend on α, only the rank does, so each α's
    threshold is read from the calibrator's sorted calibration maxima (``k = ⌈(n+1)(1−α)⌉``,
    +inf when k > n), exactly what refitting at that α gives, and the statistic of each test
    episode is computed once. η is non-increasing in α, so every alarm set, and with it the
    nominal false-alarm rate, grows with α.

    Returns:
        One row per α (ascending): ``alpha``, ``threshold`` (None: +inf), ``rank``, and the
        episode block of :func:`watchdog.evaluation.metrics.episode_metrics` (detection, early-alarm,
        nominal and benign false-alarm rates, median delay).
    """
    calibrator._check()
    maxima = calibrator.calibration_maxima_
    n = maxima.size
    stats = [calibrator.statistic(s, ep.fps) for ep, s in zip(episodes, scores, strict=True)]
    rows = []
    for a in sorted({float(x) for x in alphas}):
        if not 0.0 < a < 1.0:
            raise ConfigError(f"alpha_sweep: alpha must be in (0, 1), got {a}")
        k = conformal_rank(n, a)
        eta = float(maxima[k - 1]) if k <= n else math.inf
        first = [int(np.argmax(w > eta)) if (w > eta).any() else None for w in stats]
        block = episode_metrics(
            [ep.onset_step for ep in episodes],
            first,
            [ep.fps for ep in episodes],
            [bool(ep.benign) for ep in episodes],
        )
        rows.append({"alpha": a, "threshold": None if math.isinf(eta) else eta, "rank": k, **block})
    return rows


def write_scores(
    path: str | os.PathLike[str],
    episodes: Sequence[Episode],
    scores: Sequence[np.ndarray],
    threshold: float,
    decisions: Sequence[np.ndarray] | None = None,
) -> None:
    """Flat per-step arrays (episode_index, step, score, label, alarm) + per-episode id/failure.

    ``alarm`` is ``decisions`` (the calibrator's rule, :func:`alarms`) when given, else
    ``score > threshold``.
    """
    import io

    idx = np.concatenate([np.full(ep.T, i, np.int64) for i, ep in enumerate(episodes)])
    step = np.concatenate([np.arange(ep.T, dtype=np.int64) for ep in episodes])
    s = np.concatenate(scores)
    buf = io.BytesIO()
    np.savez(
        buf,
        episode_index=idx,
        step=step,
        score=s,
        label=np.concatenate([ep.labels for ep in episodes]),
        alarm=s > threshold if decisions is None else np.concatenate(decisions).astype(bool),
        episode_id=np.array([ep.episode_id for ep in episodes]),
        failure=np.array([ep.failure for ep in episodes]),
    )
    atomic_write_bytes(Path(path), buf.getvalue())


def jsonable(obj: Any) -> Any:
    """Replace NaN/inf by None recursively, so the JSON is strict."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
