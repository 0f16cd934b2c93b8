"""The simulation testbed's one extra error type.

It lives here rather than in :mod:`watchdog.core.errors` so that ``import watchdog`` stays free of
anything simulation-specific; it still derives from :class:`watchdog.core.errors.WatchdogError`, so the
CLI's single ``except WatchdogError`` prints it as one line.
"""

from __future__ import annotations

from watchdog.core.errors import WatchdogError


class SimError(WatchdogError, RuntimeError):
    """A scene cannot be built, rendered or run (GL backend, bad plan, bad variation, ...)."""
