"""The live-simulation monitor loop: a rollout watched step by step by an :class:`OnlineMonitor`.

Each frame's tracks go to :meth:`OnlineMonitor.update` as the simulator records it (the
rollout's ``on_record`` hook); with ``stop_at_alarm`` the rollout stops at the first alarm,
the paper's safe-stop (B.4.3). With ``inject`` the rollout carries that failure, drawn by the
same injectors as the datasets (:func:`failure_injectors.runner.make_episode`), so its true
onset is known even when the rollout stops before it. ``watchdog monitor`` is the command line.

The live camera uses the detector's training image size (``image_size_``): pixel tracks at
another size would be out of distribution from the first step. The recording rate is ``fps``,
else the calibration's (``fps_``, when it was calibrated with one), else the scene's; detectors
do not store a rate.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

import sim_tasks
from failure_injectors.runner import make_episode
from watchdog.core.episode import Episode
from watchdog.core.errors import EntityMismatchError
from watchdog.online.monitor import OnlineMonitor


def _template(
    task: str, names: tuple[str, ...], classes: Any, image_size: tuple[int, int], fps: float
) -> Episode:
    """A one-step episode that tells the monitor the task, entities, image size and rate."""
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


def monitor_rollout(
    monitor: OnlineMonitor,
    task: str,
    *,
    inject: str | None = None,
    benign: Sequence[str] = (),
    seed: int = 0,
    render: bool = False,
    fps: float | None = None,
    stop_at_alarm: bool = True,
    echo: bool = True,
    where: str = "detector",
) -> dict[str, Any]:
    """Roll out one live episode of ``task`` and monitor it.

    Args:
        monitor: The monitor of a fitted detector and a fitted calibrator; it is reset here.
        task: Scene name; must be the detector's task.
        inject: Failure mode to inject, or None (nominal).
        benign: Benign variations.
        seed: Scene seed (>= 0), as in ``watchdog generate``.
        render: Track mask centroids of rendered frames instead of camera projections.
        fps: Recording rate (None: the calibration's ``fps_``, else the scene's); should be
            the training data's.
        stop_at_alarm: Safe-stop: end the rollout at the first alarm.
        echo: Print one line per step (step, score, the calibrator's statistic W_t, threshold,
            alarm); W_t is the value compared with the threshold, the score itself for the
            paper's rule (``band="max"``, ``persist=1``).
        where: Names the model in the error message (its directory).

    Returns:
        The JSON summary: ``task, detector, inject, benign, seed, threshold``; ``alarm_step``
        (first alarm, or None); ``onset_step`` (the injection's true onset, known even when the
        rollout stopped before it; None for nominal); ``delay_steps`` (alarm - onset, negative
        for an early alarm; None unless both exist); ``steps`` (steps monitored);
        ``stopped_at_step`` (the frame at which the rollout itself stopped, None if it ran to
        the end) and ``stopped_early``; ``latency_ms_p50`` / ``latency_ms_p99`` per update;
        ``alarm_entities``: the entities blamed at the first alarm, ``[{"entity", "score"},
        ...]`` best first, end effectors left out (None for a detector that does not
        attribute, or without an alarm).

    Raises:
        UnknownNameError: ``task`` is not a scene.
        EntityMismatchError: The detector was fitted on another task or entity list.
    """
    det, cal = monitor.detector, monitor.calibrator
    scene_cls = sim_tasks.SCENES.get(task)
    if scene_cls is None:
        sim_tasks.make_scene(task)  # raises the one-line UnknownNameError
        raise AssertionError("unreachable")
    if det.task_ != task or tuple(det.entity_names_) != tuple(scene_cls.entity_names):
        raise EntityMismatchError(
            f"{where}: detector was fitted on {det.task_!r} {list(det.entity_names_)}, not {task!r} "
            f"{list(scene_cls.entity_names)}"
        )
    if fps is None:
        fps = cal.fps_ if cal.fps_ is not None else scene_cls.default_fps
    rate = float(fps)
    names = tuple(scene_cls.entity_names)
    monitor.reset(_template(task, names, scene_cls.entity_classes, det.image_size_, rate))

    def on_record(frame: int, positions: np.ndarray, valid: np.ndarray) -> bool:
        score, alarm = monitor.update((positions, valid))
        if echo:
            flag = "  ALARM" if alarm else ""
            stat = monitor.log.statistics[-1]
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
        list(benign),
        render=render,
        perception="mask" if render else "projection",
        image_size=det.image_size_,
        fps=rate,
        on_record=on_record,
    )
    return _summary(monitor, ep, task, inject, list(benign), seed)


def _summary(
    monitor: OnlineMonitor,
    ep: Episode,
    task: str,
    inject: str | None,
    benign: list[str],
    seed: int,
) -> dict[str, Any]:
    """The summary of :func:`monitor_rollout` from the monitor's log and the rolled-out episode."""
    log = monitor.log
    lat = np.asarray(log.latency_ms)
    alarm = log.first_alarm
    # a rollout stopped before the onset keeps the injection's planned onset in its meta
    onset = (
        ep.onset_step
        if ep.onset_step is not None
        else (ep.meta.get("injection") or {}).get("onset_step")
    )
    stopped = ep.meta.get("stopped_at_frame")
    return {
        "task": task,
        "detector": monitor.detector.name,
        "inject": inject,
        "benign": benign,
        "seed": seed,
        "threshold": monitor.calibrator.threshold_,
        "alarm_step": alarm,
        "onset_step": onset,
        "delay_steps": None if alarm is None or onset is None else alarm - onset,
        "steps": len(log.scores),
        "stopped_at_step": stopped,
        "stopped_early": stopped is not None,
        "latency_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
        "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
        "alarm_entities": log.alarm_entities,
    }
