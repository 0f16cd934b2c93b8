"""Stage 5, metrics: step-level metrics (paper C.3), the fit-calibrate-evaluate pipeline, the
benchmark, ablations, the regression suite (``suite/``), tracker-vs-ground-truth comparison, and
the tables, plots and report built from a run's ``results.json``."""
