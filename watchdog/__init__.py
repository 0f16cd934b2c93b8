"""robot-watchdog: object-centric, self-supervised failure detection for robot manipulation.

The data flow is scene -> episode -> graph -> detector -> calibrator -> monitor -> metrics.
``import watchdog`` stays light: numpy, scipy and h5py only; torch and mujoco load where used.
"""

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

__version__ = "0.1.0"

__all__ = [
    "CheckError",
    "ConfigError",
    "DatasetError",
    "EntityMismatchError",
    "Episode",
    "EpisodeError",
    "NotAvailableError",
    "NotFittedError",
    "UnknownNameError",
    "WatchdogError",
    "__version__",
    "check_same_entities",
    "forward_fill",
]
