"""``watchdog calibrate``: the conformal threshold of a fitted model (band, persistence)."""

from __future__ import annotations

import argparse
import sys
import warnings

from watchdog.calibration.conformal import BANDS
from watchdog.cli._args import Subparsers, folds
from watchdog.core.params import positive_int, probability


def add_parser(sub: Subparsers) -> None:
    c = sub.add_parser(
        "calibrate",
        help="conformal threshold from nominal calibration episodes (band, persistence)",
        description="Fit the conformal threshold on calib.h5. --band max is the paper's flat "
        "threshold on the per-episode maximum (B.4); --band progress standardises each step by "
        "a nominal band over time since start, estimated on the training split's out-of-fold "
        "scores (never the calibration split, so the false-alarm bound stays exact); --persist K "
        "alarms only after K steps above the band (K of the last --persist-window N).",
    )
    c.add_argument("--model", required=True)
    c.add_argument("--data", required=True, help="dataset directory (uses calib.h5) or a file")
    c.add_argument("--alpha", type=probability, default=0.05)
    c.add_argument("--band", choices=BANDS, default="max", help="max (B.4) or progress")
    c.add_argument("--persist", type=positive_int, default=1, help="steps above the band (k)")
    c.add_argument(
        "--persist-window",
        type=positive_int,
        default=None,
        help="n >= k: alarm when k of the last n steps are above the band (default n = k)",
    )
    c.add_argument(
        "--reference-data",
        default=None,
        help="band=progress: nominal episodes behind the band (its train split; default: "
        "--data's train.h5); must not overlap the calibration episodes",
    )
    c.add_argument(
        "--folds",
        type=folds,
        default=3,
        help="band=progress: K of the out-of-fold reference scores (K refits; a fusion "
        "model reuses its stored out-of-fold traces)",
    )
    c.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from watchdog.evaluation.pipeline import (
        calibrate,
        check_rule,
        load_model,
        recommended_calibration_size,
        reference_traces,
        save_calibration,
    )
    from watchdog.formats import load_episodes

    check_rule(a.alpha, a.band, a.persist, a.persist_window)  # before any data is read
    det, _ = load_model(a.model)
    calib = load_episodes(a.data, "calib")
    reference, source = None, None
    if a.band == "progress":
        ref_eps = load_episodes(a.reference_data or a.data, "train")
        reference, source = reference_traces(det, ref_eps, a.folds, calibration=calib)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cal = calibrate(
            det,
            calib,
            a.alpha,
            band=a.band,
            persist=a.persist,
            persist_window=a.persist_window,
            reference=reference,
        )
    for w in caught:
        print(f"watchdog: warning: {w.message}", file=sys.stderr)
    if cal.rank_ == cal.n_:  # η is the largest maximum: one nominal spike sets it
        print(
            f"watchdog: warning: with n={cal.n_} at alpha={cal.alpha} the threshold is the "
            f"largest calibration maximum; {recommended_calibration_size(cal.alpha)} or more "
            "calibration episodes leave 2 maxima above it (README: choosing alpha)",
            file=sys.stderr,
        )
    save_calibration(a.model, cal, reference=source)
    rule = f"band={cal.band} persist={cal.persist} of {cal.effective_window}"
    print(
        f"calibrated {det.name}: alpha={cal.alpha} {rule} n={cal.n_} threshold={cal.threshold_:.6g}"
        + (f" (reference: {source})" if source else "")
    )
    return 0
