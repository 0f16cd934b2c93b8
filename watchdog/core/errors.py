"""Typed errors, all from one base class (mink style).

Every error message is one line that names the input and the problem, so the CLI can print it
as-is and exit non-zero without a traceback.
"""

from __future__ import annotations


class WatchdogError(Exception):
    """Base class of every error this project raises on bad input or misuse."""


class EpisodeError(WatchdogError, ValueError):
    """An episode's fields are inconsistent (shapes, dtypes, NaNs, labels vs onset)."""


class DatasetError(WatchdogError, OSError):
    """A dataset file or directory is missing, truncated, or of the wrong schema."""


class NotFittedError(WatchdogError, RuntimeError):
    """A detector or calibrator was used before ``fit``."""


class EntityMismatchError(WatchdogError, ValueError):
    """An episode's task or entity list differs from the one a model was fitted on."""


class UnknownNameError(WatchdogError, KeyError):
    """An unknown detector, task, failure mode or format name was given."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it one plain line.
        return str(self.args[0]) if self.args else ""


class ConfigError(WatchdogError, ValueError):
    """Impossible option values (negative counts, alpha outside (0, 1), ...)."""


class CheckError(WatchdogError, AssertionError):
    """A detector failed one of ``check_detector``'s contract checks."""


class NotAvailableError(WatchdogError, RuntimeError):
    """A capability needs an optional dependency or a later feature that is not present."""
