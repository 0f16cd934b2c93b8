"""``watchdog fit``: fit a detector on nominal training episodes and save it."""

from __future__ import annotations

import argparse
from pathlib import Path

from watchdog.cli._args import Subparsers
from watchdog.core.errors import ConfigError
from watchdog.core.params import json_object


def add_parser(sub: Subparsers) -> None:
    f = sub.add_parser("fit", help="fit a detector on nominal training episodes")
    f.add_argument("--detector", required=True)
    f.add_argument("--data", required=True, help="dataset directory (uses train.h5) or a file")
    f.add_argument("--out", required=True, help="model directory to write")
    f.add_argument("--preset", default=None)
    f.add_argument(
        "--params",
        type=json_object,
        default=None,
        help="JSON object of hyperparameters, e.g. '{\"decay\": 0.9}' (checked against the "
        "detector's constructor)",
    )
    f.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from watchdog.detectors.registry import build_detector
    from watchdog.formats import load_episodes

    det = build_detector(a.detector, a.params, preset=a.preset, where=f"--params for {a.detector}")
    _check_model_out(Path(a.out))
    train = load_episodes(a.data, "train")
    bad = [ep.episode_id for ep in train if ep.is_failure]
    if bad:
        raise ConfigError(f"{a.data}: training episodes must be nominal; failures found: {bad[:3]}")
    det.fit(train)
    det.save(a.out)
    print(f"fitted {a.detector} on {len(train)} episodes -> {a.out}")
    return 0


def _check_model_out(out: Path) -> None:
    """Refuse an ``--out`` that a saved model would replace but is not one (a dataset, ...)."""
    if out.exists() and not (
        (out / "detector.json").is_file() or (out.is_dir() and not any(out.iterdir()))
    ):
        raise ConfigError(
            f"{out}: exists and is not a saved model directory; not replacing it "
            "(choose another --out)"
        )
