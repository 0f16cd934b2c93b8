"""``watchdog monitor``: a live sim rollout watched by a fitted, calibrated detector.

Each recorded frame's tracks go through :class:`~watchdog.online.OnlineMonitor`; the score is
streamed to stdout and the rollout stops at the first alarm (the paper's safe-stop, B.4.3). With
``--inject MODE`` the rollout carries that failure (same injectors as ``watchdog generate``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .dataset import atomic_write_json
from .episode import Episode
from .errors import ConfigError, EntityMismatchError
from .online import OnlineMonitor
from .pipeline import jsonable, load_model


def _template(
    task: str, names: tuple[str, ...], classes: Any, image_size: tuple[int, int], fps: float
) -> Episode:
    C = len(names)
    return Episode(
        task=task,
        entity_names=names,
        entity_classes=np.asarray(classes),
        positions=np.zeros((1, C, 2)),
        valid=np.ones((1, C), bool),
        labels=np.zeros(1),
        image_size=image_size,
        fps=fps,
        episode_id=f"{task}-live",
    )


def run_monitor(
    task: str,
    model: Path,
    *,
    inject: str | None = None,
    benign: list[str] | None = None,
    seed: int = 0,
    render: bool = False,
    stop_at_alarm: bool = True,
    echo: bool = True,
) -> dict[str, Any]:
    """Roll out one live episode and monitor it; returns the JSON summary."""
    import sim_tasks

    from .generate import make_episode

    det, cal = load_model(model)
    if cal is None:
        raise ConfigError(
            f"{model}: model is not calibrated; run 'watchdog calibrate --model {model}' first"
        )
    scene_cls = sim_tasks.SCENES.get(task)
    if scene_cls is None:
        sim_tasks.make_scene(task)  # raises the one-line UnknownNameError
        raise AssertionError("unreachable")
    if det.task_ != task or tuple(det.entity_names_) != tuple(scene_cls.entity_names):
        raise EntityMismatchError(
            f"{model}: detector was fitted on {det.task_!r} {list(det.entity_names_)}, not {task!r} "
            f"{list(scene_cls.entity_names)}"
        )
    mon = OnlineMonitor(det, cal)
    mon.reset(
        _template(
            task,
            tuple(scene_cls.entity_names),
            scene_cls.entity_classes,
            det.image_size_,
            float(scene_cls.default_fps),
        )
    )

    def on_record(frame: int, positions: np.ndarray, valid: np.ndarray) -> bool:
        score, alarm = mon.update((positions, valid))
        if echo:
            flag = "  ALARM" if alarm else ""
            print(
                f"step {frame:5d}  score {score:10.4f}  threshold {cal.threshold_:.4f}{flag}",
                flush=True,
            )
        return bool(alarm and stop_at_alarm)

    ep = make_episode(
        task,
        seed,
        inject,
        list(benign or ()),
        render=render,
        perception="mask" if render else "projection",
        on_record=on_record,
    )
    lat = np.asarray(mon.log.latency_ms)
    summary = {
        "task": task,
        "detector": det.name,
        "inject": inject,
        "benign": list(benign or ()),
        "seed": seed,
        "threshold": cal.threshold_,
        "alarm_step": mon.log.first_alarm,
        "onset_step": ep.onset_step
        if ep.onset_step is not None
        else (ep.meta.get("injection") or {}).get("onset_step"),
        "steps": len(mon.log.scores),
        "stopped_early": bool(mon.log.first_alarm is not None and stop_at_alarm),
        "latency_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
        "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
    }
    return summary


def main(a: argparse.Namespace) -> int:
    p = argparse.ArgumentParser(
        prog="watchdog monitor", description="Live sim rollout with online alarms and safe-stop."
    )
    p.add_argument("--task", required=True)
    p.add_argument("--model", required=True, help="fitted and calibrated model directory")
    p.add_argument("--inject", default=None, help="failure mode to inject (default: nominal)")
    p.add_argument("--benign", default=None, help="comma-separated benign variations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--render", action="store_true", help="track mask centroids from rendered frames"
    )
    p.add_argument("--no-stop", action="store_true", help="keep running after the first alarm")
    p.add_argument("--json", default=None, help="write the summary JSON here")
    p.add_argument("--quiet", action="store_true", help="do not stream per-step scores")
    args = p.parse_args(a.args)
    summary = run_monitor(
        args.task,
        Path(args.model),
        inject=args.inject,
        benign=[b for b in (args.benign or "").split(",") if b],
        seed=args.seed,
        render=args.render,
        stop_at_alarm=not args.no_stop,
        echo=not args.quiet,
    )
    if args.json:
        atomic_write_json(Path(args.json), jsonable(summary))
    alarm = summary["alarm_step"]
    print(
        f"alarm at step {alarm}" if alarm is not None else "no alarm",
        f"(onset {summary['onset_step']}, {summary['steps']} steps, p99 {summary['latency_ms_p99']:.3f} ms/step)",
        file=sys.stderr,
    )
    return 0
