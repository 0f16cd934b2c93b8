"""Reading and writing: native HDF5 datasets, atomic file writes, JSON, video.

Every file the package writes goes through :mod:`watchdog.io.atomic` (written beside the target,
then renamed), so an interrupted run never leaves a truncated file under a final name.
"""
