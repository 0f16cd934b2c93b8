"""``watchdog monitor``: a live sim rollout watched by a fitted, calibrated detector.

Each recorded frame's tracks go through :class:`~watchdog.online.monitor.OnlineMonitor`; the score is
streamed to stdout and the rollout stops at the first alarm (the paper's safe-stop, B.4.3). With
``--inject MODE`` the rollout carries that failure (same injectors as ``watchdog generate``).

The live camera uses the detector's training image size (``image_size_``): pixel tracks at
another size would be out of distribution from the first step. The recording rate is ``--fps``,
else the calibration's (``fps_``, when it was calibrated with one), else the scene's; detectors
do not store a rate. Each streamed line shows the detector score and the calibrator's
statistic W_t, the value compared with the threshold (equal to the score for the paper's rule,
``band="max"`` with ``persist=1``).

At the first alarm a detector that attributes (issue #22) also names the entities it blames:
the closing stderr line lists the top three, and the summary's ``alarm_entities`` holds it, ``[{"entity",
"score"}, ...]`` best first (end effectors left out, as in :mod:`watchdog.evaluation.localisation`; None
for a detector that does not attribute, or without an alarm).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, EntityMismatchError
from watchdog.core.params import ArgumentParser
from watchdog.evaluation.pipeline import jsonable, load_model
from watchdog.io.atomic import atomic_write_json
from watchdog.online.monitor import OnlineMonitor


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
    fps: float | None = None,
    stop_at_alarm: bool = True,
    echo: bool = True,
) -> dict[str, Any]:
    """Roll out one live episode and monitor it.

    Args:
        task: Scene name; must be the detector's task.
        model: A fitted and calibrated model directory.
        inject: Failure mode to inject, or None (nominal).
        benign: Benign variations.
        seed: Scene seed (>= 0), as in ``watchdog generate``.
        render: Track mask centroids of rendered frames instead of camera projections.
        fps: Recording rate (None: the calibration's ``fps_``, else the scene's); should be
            the training data's.
        stop_at_alarm: Safe-stop: end the rollout at the first alarm.
        echo: Print one line per step (step, score, threshold, alarm).

    Returns:
        The JSON summary: ``task, detector, inject, benign, seed, threshold``; ``alarm_step``
        (first alarm, or None); ``onset_step`` (the injection's true onset, known even when the
        rollout stopped before it; None for nominal); ``delay_steps`` (alarm - onset, negative
        for an early alarm; None unless both exist); ``steps`` (steps monitored);
        ``stopped_at_step`` (the frame at which the rollout itself stopped, None if it ran to
        the end) and ``stopped_early``; ``latency_ms_p50`` / ``latency_ms_p99`` per update;
        ``alarm_entities`` (module docstring).
    """
    import sim_tasks
    from failure_injectors.generate import make_episode

    if seed < 0:
        raise ConfigError(f"--seed {seed}: must be >= 0")
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise ConfigError(f"--fps {fps}: must be a positive number of frames per second")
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
    if fps is None:
        fps = cal.fps_ if cal.fps_ is not None else scene_cls.default_fps
    rate = float(fps)
    mon = OnlineMonitor(det, cal)
    mon.reset(
        _template(
            task, tuple(scene_cls.entity_names), scene_cls.entity_classes, det.image_size_, rate
        )
    )

    def on_record(frame: int, positions: np.ndarray, valid: np.ndarray) -> bool:
        score, alarm = mon.update((positions, valid))
        if echo:
            flag = "  ALARM" if alarm else ""
            stat = mon.log.statistics[-1]
            print(
                f"step {frame:5d}  score {score:10.4f}  statistic {stat:10.4f}  "
                f"threshold {cal.threshold_:.4f}{flag}",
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
        image_size=det.image_size_,
        fps=rate,
        on_record=on_record,
    )
    lat = np.asarray(mon.log.latency_ms)
    alarm = mon.log.first_alarm
    onset = (
        ep.onset_step
        if ep.onset_step is not None
        else (ep.meta.get("injection") or {}).get("onset_step")
    )
    stopped = ep.meta.get("stopped_at_frame")
    summary = {
        "task": task,
        "detector": det.name,
        "inject": inject,
        "benign": list(benign or ()),
        "seed": seed,
        "threshold": cal.threshold_,
        "alarm_step": alarm,
        "onset_step": onset,
        "delay_steps": None if alarm is None or onset is None else alarm - onset,
        "steps": len(mon.log.scores),
        "stopped_at_step": stopped,
        "stopped_early": stopped is not None,
        "latency_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
        "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
        "alarm_entities": mon.log.alarm_entities,
    }
    return summary


def _ranking_text(ranking: list[dict[str, Any]], top: int = 3) -> str:
    return ", ".join(f"{r['entity']} {r['score']:.3f}" for r in ranking[:top])


def main(a: argparse.Namespace) -> int:
    p = ArgumentParser(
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
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="recording rate of the training data (default: the scene's)",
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
        fps=args.fps,
        stop_at_alarm=not args.no_stop,
        echo=not args.quiet,
    )
    if args.json:
        atomic_write_json(Path(args.json), jsonable(summary))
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
