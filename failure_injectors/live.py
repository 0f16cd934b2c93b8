"""The live-simulation monitor loop: a rollout watched step by step by an :class:`OnlineMonitor`.

Each frame's tracks go to :meth:`OnlineMonitor.update` as the simulator records it (the
rollout's ``on_record`` hook); with ``stop_at_alarm`` the rollout stops at the first alarm,
the paper's safe-stop (B.4.3). With ``inject`` the rollout carries that failure, drawn by the
same injectors as the datasets (:func:`failure_injectors.runner.make_episode`), so its true
onset is known even when the rollout stops before it. ``watchdog monitor`` is the command line.

:func:`monitor_env` is the same monitor on top of the Gymnasium environment and its wrappers
(issue #19): ``Watchdog(InjectFailure(WatchdogEnv(...)), stop_on_alarm)`` driven by any policy
``policy(obs, info) -> action`` (the scripted :class:`~sim_tasks.envs.ExpertPolicy`, or a learned
:class:`~sim_tasks.policies.BCPolicy`). With the expert it streams the very scores, alarms and
summary of :func:`monitor_rollout` (``tests/test_monitor_env.py``).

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
from watchdog.core.errors import ConfigError, EntityMismatchError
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
    det = monitor.detector
    scene_cls, rate = _check(monitor, task, fps, where)
    names = tuple(scene_cls.entity_names)
    monitor.reset(_template(task, names, scene_cls.entity_classes, det.image_size_, rate))

    def on_record(frame: int, positions: np.ndarray, valid: np.ndarray) -> bool:
        score, alarm = monitor.update((positions, valid))
        if echo:
            _echo(monitor, frame, score, alarm)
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


def _check(monitor: OnlineMonitor, task: str, fps: float | None, where: str) -> tuple[Any, float]:
    """The scene class of ``task`` and the live recording rate; the detector must be the task's."""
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
    return scene_cls, float(fps)


def _echo(monitor: OnlineMonitor, frame: int, score: float, alarm: bool) -> None:
    """One streamed line: step, score, the calibrator's statistic W_t, threshold, alarm."""
    flag = "  ALARM" if alarm else ""
    stat = monitor.log.statistics[-1]
    print(
        f"step {frame:5d}  score {score:10.4f}  statistic {stat:10.4f}  "
        f"threshold {monitor.calibrator.threshold_:.4f}{flag}",
        flush=True,
    )


def monitor_env(
    monitor: OnlineMonitor,
    task: str,
    *,
    policy: Any = None,
    policy_name: str = "expert",
    inject: str | None = None,
    benign: Sequence[str] = (),
    seed: int = 0,
    render: bool = False,
    fps: float | None = None,
    stop_at_alarm: bool = True,
    echo: bool = True,
    where: str = "detector",
    action_mode: str = "ee",
    keep: list[Episode] | None = None,
    max_frames: int | None = None,
) -> dict[str, Any]:
    """:func:`monitor_rollout` on the Gymnasium environment, with any policy in the loop.

    Builds ``Watchdog(InjectFailure(WatchdogEnv(task, ...), inject, benign=benign),
    detector, calibrator, stop_on_alarm)`` at the detector's image size and the live rate
    (as :func:`monitor_rollout` chooses them) and rolls ``policy(obs, info) -> action`` out from
    scene seed ``seed`` (``policy.reset(seed)`` first, when it has one), streaming one line per
    recorded frame.

    Args:
        monitor: Its detector and calibrator are used (the wrapper keeps its own monitor).
        policy: The policy; None for the scripted :class:`~sim_tasks.envs.ExpertPolicy`. A policy
            with a ``config`` (a :class:`~sim_tasks.policies.BCPolicy`) must have been trained
            on ``task`` at the detector's image size and the live rate.
        policy_name: What the summary's ``policy`` says (``"expert"``, the policy's directory).
        action_mode: The env's action mode (:mod:`sim_tasks.envs.actions`); the policy's actions
            must be in it (the expert's always are).
        max_frames: End (truncate) the episode after this many recorded frames (a learned
            policy that never finishes runs to the scene's time limit otherwise).
        keep: If given, the rolled-out Episode (labelled as ``make_episode`` labels it) is
            appended here.
        inject, benign, seed, render, fps, stop_at_alarm, echo, where: As in
            :func:`monitor_rollout`.

    Returns:
        :func:`monitor_rollout`'s summary, plus ``policy`` (``policy_name``) and ``success``
        (the task check of the final state).

    Raises:
        UnknownNameError, EntityMismatchError: As :func:`monitor_rollout`.
        ConfigError: A learned policy of another task, image size or rate.
    """
    import sim_tasks.envs as envs  # gymnasium: only for the env loop

    from .wrappers import InjectFailure

    det = monitor.detector
    _, rate = _check(monitor, task, fps, where)
    image_size = tuple(int(v) for v in det.image_size_)
    cfg = getattr(policy, "config", None)
    if cfg is not None:
        want = (getattr(cfg, "task", task), tuple(getattr(cfg, "image_size", image_size)))
        got = (task, image_size)
        p_fps = float(getattr(cfg, "fps", rate))
        if want != got or abs(p_fps - rate) > 1e-9:
            raise ConfigError(
                f"policy {policy_name}: trained on {want[0]!r} at {list(want[1])} px, {p_fps:g} fps;"
                f" the monitor runs {task!r} at {list(image_size)} px, {rate:g} fps"
            )
    if policy is None:
        policy = envs.ExpertPolicy()
    base = envs.WatchdogEnv(
        task,
        image_size=image_size,
        fps=rate,
        perception="mask" if render else "projection",
        action_mode=action_mode,
        max_frames=max_frames,
    )
    env = envs.Watchdog(
        InjectFailure(base, inject, benign=list(benign)), det, monitor.calibrator, stop_at_alarm
    )
    try:
        if hasattr(policy, "reset"):
            policy.reset(int(seed))
        obs, info = env.reset(seed=int(seed))
        watch = env.monitor
        while True:
            if echo and info["recorded"]:
                w = info["watchdog"]
                _echo(watch, int(w["frame"]), float(w["score"]), bool(w["alarm"]))
            if base.sim is not None and base.sim.finished and base.episode is not None:
                break  # stopped at reset (an alarm on frame 0)
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            if terminated or truncated:
                if echo and info["recorded"]:
                    w = info["watchdog"]
                    _echo(watch, int(w["frame"]), float(w["score"]), bool(w["alarm"]))
                break
        ep = base.episode
        out = _summary(watch, ep, task, inject, list(benign), seed)
    finally:
        env.close()
    if keep is not None:
        keep.append(ep)
    out["policy"] = policy_name
    out["success"] = bool(ep.meta["success"])
    return out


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
