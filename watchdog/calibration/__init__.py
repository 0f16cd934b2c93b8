"""Stage 3, calibration (paper §3.4, B.4): conformal thresholds on nominal scores, not on models."""

from watchdog.calibration.conformal import ConformalCalibrator, conformal_rank, min_calibration_size

__all__ = ["ConformalCalibrator", "conformal_rank", "min_calibration_size"]
