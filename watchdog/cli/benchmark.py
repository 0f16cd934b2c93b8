"""``watchdog benchmark``: generate the dataset if needed, then run the study.

The generation (``failure_injectors``) is wired in here, the one layer that knows both the
simulator and the library (:func:`watchdog.evaluation.benchmark.run_benchmark`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from failure_injectors.generate import generate_dataset
from watchdog.evaluation.benchmark import EXIT_BELOW_FLOOR, run_benchmark


def main(a: argparse.Namespace) -> int:
    dets = [d.strip() for d in a.detectors.split(",") if d.strip()]
    train_sizes = [int(x) for x in a.train_sizes.split(",")] if a.train_sizes else None
    results = run_benchmark(
        a.task,
        Path(a.out),
        dets,
        data=Path(a.data) if a.data else None,
        alpha=a.alpha,
        seed=a.seed,
        sizes={"train": a.train, "calib": a.calib, "test_per_mode": a.test_per_mode},
        train_sizes=train_sizes,
        video=a.video,
        workers=a.workers,
        model_seed=a.model_seed,
        bands=a.bands,
        persist=a.persist,
        persist_window=a.persist_window,
        n_folds=a.folds,
        generate=generate_dataset,
    )
    print((Path(a.out) / "results.md").read_text())
    below = []
    for r in results["results"]:
        aupr, mcc = r["step"]["aupr"] or 0.0, r["step"]["max_mcc"] or 0.0
        if a.min_aupr is not None and aupr < a.min_aupr:
            below.append(f"{r['detector']} AUPR {aupr:.3f} < {a.min_aupr}")
        if a.min_mcc is not None and mcc < a.min_mcc:
            below.append(f"{r['detector']} max-MCC {mcc:.3f} < {a.min_mcc}")
    if below:
        print("watchdog: error: below floor: " + "; ".join(below), file=sys.stderr)
        return EXIT_BELOW_FLOOR
    return 0
