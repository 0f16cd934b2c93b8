"""``watchdog generate``: a simulated nominal + failure dataset (train, calib, test splits)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from watchdog.cli._args import Subparsers, csv_list
from watchdog.core.params import count, positive_int


def add_parser(sub: Subparsers) -> None:
    g = sub.add_parser("generate", help="generate a simulated nominal + failure dataset")
    g.add_argument("--task", required=True, help="table_setting or conveyor_sorting")
    g.add_argument("--out", required=True, help="output dataset directory")
    g.add_argument(
        "--embodiment",
        default="gripper",
        help="robot: gripper (default, the floating mocap gripper), so101, panda, aloha, or "
        "paper (the task's own robot: so101 for conveyor_sorting, aloha for table_setting)",
    )
    g.add_argument("--seed", type=count, default=0)
    g.add_argument("--train", type=count, default=100, help="nominal training episodes")
    g.add_argument("--calib", type=count, default=30, help="nominal calibration episodes")
    g.add_argument(
        "--test-per-mode",
        type=count,
        default=10,
        help="test episodes per mode (nominal, each benign, each failure)",
    )
    g.add_argument(
        "--failures",
        default=None,
        help="comma-separated failure modes (default: all of the task's)",
    )
    g.add_argument(
        "--benign",
        default=None,
        help="comma-separated benign variations (default: distractor, camera_shift, lighting; "
        "opt-in: object_color, object_size, table_texture, light_direction, camera_pose, "
        "background)",
    )
    g.add_argument(
        "--video",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="render and write mp4s",
    )
    g.add_argument(
        "--perception",
        choices=("projection", "mask"),
        default=None,
        help="positions from camera projection or mask centroids (default: mask with --video)",
    )
    g.add_argument("--workers", type=positive_int, default=1)
    g.add_argument("--executor", choices=("process", "ray"), default="process")
    g.add_argument(
        "--resume", action="store_true", help="keep completed episodes of an interrupted run"
    )
    g.add_argument("--overwrite", action="store_true", help="replace an existing output directory")
    g.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from failure_injectors.generate import generate_dataset  # MuJoCo: only when generating

    summary = generate_dataset(
        task=a.task,
        out=Path(a.out),
        seed=a.seed,
        n_train=a.train,
        n_calib=a.calib,
        n_test_per_mode=a.test_per_mode,
        failures=None if a.failures is None else csv_list(a.failures),
        benign=None if a.benign is None else csv_list(a.benign),
        video=a.video,
        perception=a.perception,
        workers=a.workers,
        executor=a.executor,
        resume=a.resume,
        overwrite=a.overwrite,
        progress=True,
        embodiment=a.embodiment,
    )
    print(json.dumps(summary, indent=2))
    return 0
