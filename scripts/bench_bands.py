"""Episode detection rate and false alarms per calibration band and persistence (issue 16).

For each detector: fit on train, score calib and test (and optional extra held-out nominal
episodes), take reference traces for ``band="progress"`` from the training split
(out of fold, :func:`watchdog.detectors.fusion.reference_scores`), then calibrate every
(band, persist) configuration on the same calib scores and evaluate it on the test episodes.

Example::

    .venv/bin/python scripts/bench_bands.py --data /tmp/f_data/conveyor_sorting \\
        --nominal /tmp/f_data/conveyor_sorting_nominal --detectors tpc:scene logpzo:cpu \\
        "fuse:tpc:scene+logpzo:cpu" --alpha 0.1 --json /tmp/bands.json
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.calibration.conformal import ConformalCalibrator
from watchdog.detectors.fusion import (
    FusionDetector,
    parse_detector_spec,
    parse_fusion_preset,
    parse_member,
    reference_scores,
)
from watchdog.detectors.registry import detector_class, make_detector
from watchdog.evaluation.metrics import evaluate_scores
from watchdog.formats import load_episodes


def _quiet(name: str) -> dict[str, Any]:
    """``progress=False`` for the detectors that draw a training bar."""
    return (
        {"progress": False}
        if "progress" in inspect.signature(detector_class(name)).parameters
        else {}
    )


def _detector(spec: str, n_folds: int) -> Any:
    name, preset = parse_detector_spec(spec)
    if name != "fuse":
        return make_detector(name, preset=preset, **_quiet(name))
    members, combine = parse_fusion_preset(preset or "")
    quiet = {m: _quiet(parse_member(m)[0]) for m in members}
    return FusionDetector(
        members=members,
        combine=combine or "max",
        n_folds=n_folds,
        member_params={m: p for m, p in quiet.items() if p} or None,
    )


def _row(spec: str, band: str, k: int, rec: dict[str, Any], cal: ConformalCalibrator) -> dict:
    ep = rec["episode"]
    return {
        "detector": spec,
        "band": band,
        "persist": k,
        "threshold": cal.threshold_,
        "detection_rate": ep["detection_rate"],
        "early_alarm_rate": ep["early_alarm_rate"],
        "nominal_far": ep["nominal_false_alarm_rate"],
        "benign_far": {
            b: v["episode"]["benign_false_alarm_rate"]
            for b, v in rec["per_benign"].items()
            if b != "none"
        },
        "per_mode_detection": {
            m: v["episode"]["detection_rate"] for m, v in rec["per_failure"].items()
        },
        "median_delay_s": ep["median_delay_s"],
    }


def run(a: argparse.Namespace) -> list[dict[str, Any]]:
    train = load_episodes(a.data, "train")
    calib = load_episodes(a.data, "calib")
    test = load_episodes(a.data, "test")
    extra = load_episodes(a.nominal, "calib") if a.nominal else []
    fps = train[0].fps
    rows = []
    for spec in a.detectors:
        t0 = time.perf_counter()
        det = _detector(spec, a.n_folds).fit(train)
        ref = reference_scores(det, train, a.n_folds)
        s_cal = [det.score(ep) for ep in calib]
        s_test = [det.score(ep) for ep in test]
        s_extra = [det.score(ep) for ep in extra]
        print(f"{spec}: fitted and scored in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        for band in a.bands:
            for k in a.persist:
                cal = ConformalCalibrator(a.alpha, band=band, persist=k).fit(s_cal, ref, fps)
                stats = [cal.statistic(s) for s in s_test]
                row = _row(spec, band, k, evaluate_scores(test, stats, cal.threshold_), cal)
                alarms = [cal.first_alarm(s) is not None for s in s_extra]
                row["heldout_nominal_far"] = float(np.mean(alarms)) if alarms else None
                row["n_heldout_nominal"] = len(alarms)
                rows.append(row)
    return rows


def _fmt(v: Any) -> str:
    return "–" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.2f}"


def markdown(rows: list[dict[str, Any]]) -> str:
    modes = sorted({m for r in rows for m in r["per_mode_detection"]})
    benign = sorted({b for r in rows for b in r["benign_far"]})
    head = [
        "detector",
        "band",
        "k",
        "det. rate",
        *modes,
        "early",
        "nom. FAR",
        "held-out FAR",
        *benign,
        "median delay s",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["detector"], r["band"], str(r["persist"]), _fmt(r["detection_rate"])]
        cells += [_fmt(r["per_mode_detection"].get(m)) for m in modes]
        cells += [
            _fmt(r["early_alarm_rate"]),
            _fmt(r["nominal_far"]),
            _fmt(r["heldout_nominal_far"]),
        ]
        cells += [_fmt(r["benign_far"].get(b)) for b in benign]
        cells += [_fmt(r["median_delay_s"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="dataset dir (train/calib/test.h5)")
    p.add_argument("--nominal", type=Path, help="extra held-out nominal episodes (its calib.h5)")
    p.add_argument("--detectors", nargs="+", default=["tpc:scene", "logpzo:cpu"])
    p.add_argument("--bands", nargs="+", default=["max", "progress"])
    p.add_argument("--persist", nargs="+", type=int, default=[1, 3])
    p.add_argument("--alpha", type=float, default=0.1)
    p.add_argument("--n-folds", type=int, default=3)
    p.add_argument("--json", type=Path)
    a = p.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        rows = run(a)
    print(markdown(rows))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
