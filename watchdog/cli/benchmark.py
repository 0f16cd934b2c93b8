"""``watchdog benchmark``: generate the dataset if needed, then run the study.

The generation (``failure_injectors``) is wired in here, the one layer that knows both the
simulator and the library (:func:`watchdog.evaluation.benchmark.run_benchmark`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from watchdog.calibration.conformal import BANDS
from watchdog.cli._args import Subparsers, csv_list, folds
from watchdog.cli.fit import add_training_arguments, training_options
from watchdog.core.params import count, finite_float, int_list, positive_int, probability
from watchdog.evaluation.pipeline import DEFAULT_BANDS, DEFAULT_PERSIST


def _bands(text: str) -> list[str]:
    items = csv_list(text)
    bad = [b for b in items if b not in BANDS]
    if not items or bad:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated bands from {', '.join(BANDS)}, got {text!r}"
        )
    return list(dict.fromkeys(items))


def _persist_list(text: str) -> list[int]:
    return list(dict.fromkeys(int(x) for x in int_list(text).split(",") if x.strip()))


def add_parser(sub: Subparsers) -> None:
    b = sub.add_parser("benchmark", help="generate, fit, calibrate and evaluate several detectors")
    b.add_argument("--task", required=True)
    b.add_argument("--data", default=None)
    b.add_argument("--detectors", required=True)
    b.add_argument("--out", required=True)
    b.add_argument(
        "--alpha",
        type=probability,
        default=0.1,
        help="episode false-alarm rate (default 0.1: with the default calibration size the "
        "threshold is the 3rd largest calibration maximum, not the largest)",
    )
    b.add_argument(
        "--bands",
        type=_bands,
        default=list(DEFAULT_BANDS),
        help="comma-separated calibration bands, each evaluated without rescoring "
        f"(default {','.join(DEFAULT_BANDS)}; the first band and persistence give the "
        "per-detector tables)",
    )
    b.add_argument(
        "--persist",
        type=_persist_list,
        default=list(DEFAULT_PERSIST),
        help="comma-separated k: steps above the band an alarm needs "
        f"(default {','.join(map(str, DEFAULT_PERSIST))}); every band x k is a row",
    )
    b.add_argument(
        "--persist-window",
        type=positive_int,
        default=None,
        help="n >= every k: k of the last n steps (default n = k, consecutive)",
    )
    b.add_argument(
        "--folds",
        type=folds,
        default=3,
        help="band progress: K of the out-of-fold reference scores (K extra fits per "
        "detector; a fusion reuses its stored out-of-fold traces)",
    )
    b.add_argument("--seed", type=count, default=0, help="dataset seed (when it is generated)")
    b.add_argument(
        "--model-seed",
        type=count,
        default=None,
        help="seed of the learned detectors (their default when omitted); one run per seed "
        "feeds 'watchdog ablation'",
    )
    b.add_argument("--min-aupr", type=finite_float, default=None)
    b.add_argument("--min-mcc", type=finite_float, default=None)
    b.add_argument(
        "--train-sizes",
        type=int_list,
        default=None,
        help="e.g. 5,10,25,50,100: few-shot curve (Fig. 8)",
    )
    b.add_argument(
        "--train", type=count, default=100, help="sizes used when the dataset is generated"
    )
    b.add_argument(
        "--calib",
        type=count,
        default=None,
        help="calibration episodes when generated (default: max(30, the size at which α's "
        "threshold leaves 2 calibration maxima above it), 30 at α = 0.1, 59 at α = 0.05)",
    )
    b.add_argument("--test-per-mode", type=count, default=10)
    b.add_argument("--video", action=argparse.BooleanOptionalAction, default=False)
    b.add_argument("--workers", type=positive_int, default=1)
    add_training_arguments(b)
    b.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from failure_injectors.generate import generate_dataset  # MuJoCo: only when benchmarking
    from watchdog.evaluation.benchmark import EXIT_BELOW_FLOOR, run_benchmark

    dets = [d.strip() for d in a.detectors.split(",") if d.strip()]
    run_options = training_options(a)  # a missing CUDA device fails here, before generating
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
        run_options=run_options,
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
