"""``watchdog generate``: a simulated nominal + failure dataset (train, calib, test splits).

With ``--policy P`` (a ``watchdog policy train`` directory) it rolls out that learned policy
instead of the scripted generator and writes a natural-failure dataset (issue #19 item 5):
``test.h5``, each episode labelled from the simulator's own state by the event rules of
``docs/gym.md``, and a manifest with the per-mode counts, labels and onsets; the same as
``watchdog policy generate``. Scene seeds are ``200000 + --seed`` onwards (that command's
default first seed, clear of the generator's demonstration seeds).
"""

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
        "--cameras",
        default=None,
        help="comma-separated views to record, one mp4 each (implies --video): top (the "
        "default main camera), front (table_setting), left_wrist,right_wrist (aloha); "
        "default: the scene's one camera",
    )
    g.add_argument(
        "--track-camera",
        default=None,
        help="the view whose masks (or projection) give the positions (default: main, the "
        "top view)",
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
    g.add_argument(
        "--policy",
        type=Path,
        default=None,
        help="a 'watchdog policy train' directory: roll it out and label its natural failures",
    )
    g.add_argument("--episodes", type=positive_int, default=20, help="with --policy: the rollouts")
    g.add_argument("--stress", action="store_true", help="with --policy: the stress distribution")
    g.set_defaults(func=run)


# Options of the scripted generator that a policy's rollouts do not take (value when unset).
_SCRIPTED_ONLY = {
    "failures": None,
    "benign": None,
    "video": False,
    "cameras": None,
    "track_camera": None,
    "perception": None,
    "workers": 1,
    "executor": "process",
    "resume": False,
    "embodiment": "gripper",
}
NATURAL_FIRST_SEED = 200_000


def _run_policy(a: argparse.Namespace) -> int:
    """``--policy``: the natural-failure dataset of a learned policy's rollouts."""
    from sim_tasks.policies import BCPolicy, generate_natural
    from watchdog.core.errors import ConfigError

    given = [k for k, unset in _SCRIPTED_ONLY.items() if getattr(a, k) != unset]
    if given:
        flags = ", ".join("--" + k.replace("_", "-") for k in given)
        raise ConfigError(f"generate --policy: {flags} only apply to the scripted generator")
    policy = BCPolicy.load(a.policy)
    cfg = policy.config
    if cfg.task != a.task:
        raise ConfigError(f"generate --policy {a.policy}: trained on {cfg.task!r}, not {a.task!r}")
    env = None
    if a.stress:
        import sim_tasks.envs as envs
        from failure_injectors.stress import Stress

        env = Stress(envs.WatchdogEnv(cfg.task, image_size=cfg.image_size, fps=cfg.fps))
    first = NATURAL_FIRST_SEED + a.seed
    summary = generate_natural(
        policy,
        Path(a.out),
        range(first, first + a.episodes),
        overwrite=a.overwrite,
        env=env,
        distribution="stress" if a.stress else "nominal",
    )
    print(json.dumps(summary, indent=2, default=str))
    return 0


def run(a: argparse.Namespace) -> int:
    if a.policy is not None:
        return _run_policy(a)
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
        cameras=None if a.cameras is None else csv_list(a.cameras),
        track_camera=a.track_camera,
    )
    print(json.dumps(summary, indent=2))
    return 0
