"""``watchdog monitor``: a live sim rollout watched by a fitted, calibrated detector.

The score is streamed to stdout, one line per step, and the rollout stops at the first alarm
(the paper's safe-stop, B.4.3); with ``--inject MODE`` it carries that failure (same injectors
as ``watchdog generate``). The loop is :func:`failure_injectors.live.monitor_rollout` (its
docstring: image size, recording rate, the summary); this module is the command line.

With ``--policy`` the loop runs on the Gymnasium environment instead (issue #19):
``Watchdog(InjectFailure(WatchdogEnv))`` with stop-on-alarm, driven by a learned policy
(``--policy DIR``, a :class:`~sim_tasks.policies.BCPolicy` saved by ``watchdog policy train``) or
the scripted expert (``--policy expert``, the same episodes and scores as without ``--policy``);
:func:`failure_injectors.live.monitor_env`. The summary then also has ``policy`` and ``success``.

At the first alarm a detector that attributes (issue #22) also names the entities it blames:
the closing stderr line lists the top three, and the summary's ``alarm_entities`` holds them.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from watchdog.cli._args import Subparsers
from watchdog.core.errors import ConfigError


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser(
        "monitor",
        help="live sim rollout with online alarms and safe-stop",
        description="Live sim rollout with online alarms and safe-stop.",
    )
    p.add_argument("--task", required=True)
    p.add_argument("--model", required=True, help="fitted and calibrated model directory")
    p.add_argument("--inject", default=None, help="failure mode to inject (default: nominal)")
    p.add_argument("--benign", default=None, help="comma-separated benign variations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--policy",
        default=None,
        help="drive the gymnasium env with this policy: a 'watchdog policy train' directory, "
        "or 'expert' (default: the scripted rollout loop)",
    )
    p.add_argument(
        "--render", action="store_true", help="track mask centroids from rendered frames"
    )
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="recording rate of the training data (default: the scene's)",
    )
    p.add_argument(
        "--max-frames",
        type=int,
        default=None,
        help="with --policy: end the episode after this many recorded frames",
    )
    p.add_argument("--no-stop", action="store_true", help="keep running after the first alarm")
    p.add_argument("--json", default=None, help="write the summary JSON here")
    p.add_argument("--quiet", action="store_true", help="do not stream per-step scores")
    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from failure_injectors.live import monitor_rollout  # MuJoCo: only when monitoring
    from watchdog.evaluation.pipeline import jsonable, load_model
    from watchdog.io.atomic import atomic_write_json
    from watchdog.online.monitor import OnlineMonitor

    if a.seed < 0:
        raise ConfigError(f"--seed {a.seed}: must be >= 0")
    if a.fps is not None and not (math.isfinite(a.fps) and a.fps > 0):
        raise ConfigError(f"--fps {a.fps}: must be a positive number of frames per second")
    if a.max_frames is not None and (a.policy is None or a.max_frames < 1):
        raise ConfigError(f"--max-frames {a.max_frames}: must be >= 1, and needs --policy")
    model = Path(a.model)
    det, cal = load_model(model)
    if cal is None:
        raise ConfigError(
            f"{model}: model is not calibrated; run 'watchdog calibrate --model {model}' first"
        )
    common: dict[str, Any] = {
        "inject": a.inject,
        "benign": [b for b in (a.benign or "").split(",") if b],
        "seed": a.seed,
        "render": a.render,
        "fps": a.fps,
        "stop_at_alarm": not a.no_stop,
        "echo": not a.quiet,
        "where": str(model),
    }
    if a.policy is None:
        summary = monitor_rollout(OnlineMonitor(det, cal), a.task, **common)
    else:
        from failure_injectors.live import monitor_env

        policy = None
        if a.policy != "expert":
            from sim_tasks.policies import BCPolicy  # torch: only for a learned policy

            policy = BCPolicy.load(a.policy)
        summary = monitor_env(
            OnlineMonitor(det, cal),
            a.task,
            policy=policy,
            policy_name=a.policy,
            max_frames=a.max_frames,
            **common,
        )
    if a.json:
        atomic_write_json(Path(a.json), jsonable(summary))
    alarm = summary["alarm_step"]
    p99 = summary["latency_ms_p99"]
    ents = summary["alarm_entities"]
    print(
        f"alarm at step {alarm}" if alarm is not None else "no alarm",
        *([f"[entities: {_ranking_text(ents)}]"] if ents else []),
        f"(onset {summary['onset_step']}, {summary['steps']} steps, "
        f"p99 {'-' if p99 is None else f'{p99:.3f}'} ms/step)",
        file=sys.stderr,
    )
    return 0


def _ranking_text(ranking: list[dict[str, Any]], top: int = 3) -> str:
    return ", ".join(f"{r['entity']} {r['score']:.3f}" for r in ranking[:top])
