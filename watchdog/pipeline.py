"""fit -> calibrate -> evaluate, shared by the CLI, the benchmark and the demo."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from .calibration import ConformalCalibrator
from .dataset import atomic_write_bytes, atomic_write_json, read_json
from .detector import BaseDetector
from .episode import Episode
from .errors import DatasetError, WatchdogError
from .localisation import evaluate_localisation
from .metrics import evaluate_scores
from .params import CalibrationRecord, validate
from .registry import load_detector

CALIBRATION_FILE = "calibration.json"


def score_all(
    detector: BaseDetector, episodes: Sequence[Episode], desc: str | None = None
) -> list[np.ndarray]:
    """Score each episode, with a progress bar on stderr when ``desc`` is given."""
    it = tqdm(
        episodes, desc=desc, leave=False, disable=True if desc is None else None
    )  # None: off when not a TTY
    return [detector.score(ep) for ep in it]


def calibrate(
    detector: BaseDetector, episodes: Sequence[Episode], alpha: float = 0.05
) -> ConformalCalibrator:
    """Conformal calibrator fitted on the detector's scores of nominal ``episodes``."""
    bad = [ep.episode_id for ep in episodes if ep.is_failure]
    if bad:
        raise DatasetError(f"calibration episodes must be nominal; failures found: {bad[:3]}")
    return ConformalCalibrator(alpha).fit(score_all(detector, episodes, "calibrate"))


def save_calibration(model_dir: str | os.PathLike[str], calibrator: ConformalCalibrator) -> None:
    atomic_write_json(Path(model_dir) / CALIBRATION_FILE, calibrator.to_dict())


def load_model(
    model_dir: str | os.PathLike[str],
) -> tuple[BaseDetector, ConformalCalibrator | None]:
    """A saved detector and its calibration (None if not calibrated yet)."""
    det = load_detector(model_dir)
    f = Path(model_dir) / CALIBRATION_FILE
    if not f.is_file():
        return det, None
    return det, read_calibration(f)


def read_calibration(path: str | os.PathLike[str]) -> ConformalCalibrator:
    """The calibrator saved in ``path``; any malformed file raises one DatasetError line.

    Field types are checked against :class:`~watchdog.params.CalibrationRecord` (fields a newer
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


def evaluate(
    detector: BaseDetector, calibrator: ConformalCalibrator, episodes: Sequence[Episode]
) -> tuple[dict[str, Any], list[np.ndarray]]:
    """The evaluate record (spine schema) and the per-episode scores."""
    scores = score_all(detector, episodes, f"evaluate {detector.name}")
    record = {
        "detector": detector.name,
        "task": detector.task_,
        "alpha": float(calibrator.alpha),
        "threshold": None if math.isinf(calibrator.threshold_) else calibrator.threshold_,
        "n_test": len(episodes),
        **evaluate_scores(episodes, scores, calibrator.threshold_),
    }
    # Failure localisation (issue #22): top-1/top-2 at the calibrated first alarms, end
    # effectors unranked; None for a detector that does not attribute.
    loc = evaluate_localisation(detector, calibrator, episodes, scores)
    record["localisation"] = loc
    for mode, block in record["per_failure"].items():  # per-mode rows of the tables
        block["localisation"] = None if loc is None else loc["per_failure"].get(mode)
    return record, scores


def write_scores(
    path: str | os.PathLike[str],
    episodes: Sequence[Episode],
    scores: Sequence[np.ndarray],
    threshold: float,
) -> None:
    """Flat per-step arrays (episode_index, step, score, label, alarm) + per-episode id/failure."""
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
        alarm=s > threshold,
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
