"""Stage 4, monitoring: a fitted detector and its calibrator, fed one observation at a time."""

from watchdog.online.monitor import MonitorLog, Observation, OnlineMonitor

__all__ = ["MonitorLog", "Observation", "OnlineMonitor"]
