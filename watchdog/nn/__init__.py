"""Torch building blocks of the learned detectors (imported only by ``watchdog.gnnt`` and
``watchdog.learned_baselines``, so that ``import watchdog`` never loads torch)."""
