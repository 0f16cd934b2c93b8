"""``watchdog evaluate``: score the test episodes of a calibrated model; step/episode metrics."""

from __future__ import annotations

import argparse
from pathlib import Path

from watchdog.cli._args import Subparsers
from watchdog.core.errors import ConfigError


def add_parser(sub: Subparsers) -> None:
    e = sub.add_parser("evaluate", help="score test episodes and report step/episode metrics")
    e.add_argument("--model", required=True)
    e.add_argument("--data", required=True, help="dataset directory (uses test.h5) or a file")
    e.add_argument("--json", default=None, help="write the evaluate record here")
    e.add_argument("--scores", default=None, help="write per-step scores (.npz) here")
    e.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from watchdog.evaluation.pipeline import alarms, evaluate, jsonable, load_model, write_scores
    from watchdog.evaluation.tables import overall_table, per_mode_table, point_label
    from watchdog.formats import load_episodes
    from watchdog.io.atomic import atomic_write_json

    det, cal = load_model(a.model)
    if cal is None:
        raise ConfigError(
            f"{a.model}: model is not calibrated; run 'watchdog calibrate --model {a.model}' first"
        )
    test = load_episodes(a.data, "test")
    record, scores = evaluate(det, cal, test)
    if a.json:
        atomic_write_json(Path(a.json), jsonable(record))
    if a.scores:
        write_scores(a.scores, test, scores, cal.threshold_, alarms(cal, test, scores))
    print(overall_table([record], label=point_label))
    print()
    print(per_mode_table([record], label=point_label))
    return 0
