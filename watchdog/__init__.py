"""robot-watchdog: object-centric, self-supervised failure detection for robot manipulation.

The data flow is scene -> episode -> graph -> detector -> calibrator -> monitor -> metrics, and
the sub-packages follow it: ``core`` (episode, graph, errors, typed validation), ``io`` and
``formats`` (datasets in and out), ``perception`` (tracks from video), ``detectors``,
``calibration``, ``online`` (the step-by-step monitor), ``evaluation`` (metrics, benchmark,
suite, report) and ``cli``. The simulated testbed lives beside it in ``sim_tasks`` (scenes) and
``failure_injectors`` (injections, dataset generation); the library never imports it
(import-linter contracts in ``pyproject.toml``).

The names below are the stable public API (README, "Python API"); deeper module paths may move.
``import watchdog`` stays light: NumPy, SciPy, h5py and tqdm; torch and MuJoCo load only in the
detectors and the testbed that need them.

Example::

    import watchdog as wd

    train = wd.load_episodes("data/table_setting", "train")
    det = wd.make_detector("tpc").fit(train)
    cal = wd.calibrate(det, wd.load_episodes("data/table_setting", "calib"), alpha=0.1)
    record, scores = wd.evaluate(det, cal, wd.load_episodes("data/table_setting", "test"))
"""

from watchdog.calibration.conformal import ConformalCalibrator
from watchdog.core.episode import Episode, check_same_entities, forward_fill
from watchdog.core.errors import (
    CheckError,
    ConfigError,
    DatasetError,
    EntityMismatchError,
    EpisodeError,
    NotAvailableError,
    NotFittedError,
    UnknownNameError,
    WatchdogError,
)
from watchdog.detectors.base import BaseDetector, Detector, check_detector
from watchdog.detectors.registry import detector_names, load_detector, make_detector
from watchdog.evaluation.pipeline import calibrate, evaluate, score_all
from watchdog.formats import load_episodes, write_dataset
from watchdog.online.monitor import OnlineMonitor

__version__ = "0.1.0"

__all__ = [
    "BaseDetector",
    "CheckError",
    "ConfigError",
    "ConformalCalibrator",
    "DatasetError",
    "Detector",
    "EntityMismatchError",
    "Episode",
    "EpisodeError",
    "NotAvailableError",
    "NotFittedError",
    "OnlineMonitor",
    "UnknownNameError",
    "WatchdogError",
    "__version__",
    "calibrate",
    "check_detector",
    "check_same_entities",
    "detector_names",
    "evaluate",
    "forward_fill",
    "load_detector",
    "load_episodes",
    "make_detector",
    "score_all",
    "write_dataset",
]
