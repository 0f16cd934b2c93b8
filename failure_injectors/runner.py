"""``make_episode``: one nominal, benign or injected episode, labelled with its exact onset.

Per call (all deterministic given ``task``, ``seed``, the modes and ``attempt``)::

    scene.reset(scene_rng(seed)); plan = scene.make_plan()   # the episode's initial state
    params[name] = injector.sample(injector_rng(seed, name, attempt), scene, plan)
    twin = rollout(scene + benign variation, seed)               # nominal twin, physics only
    ep   = rollout(scene + benign variation, seed, failure hooks, render/video as asked)
    onset = first_difference(ep, twin)                           # failure episodes only
    outcome = task check (final state, pick order, bins); injector.check(ep, params)

A failed check raises :class:`~failure_injectors.base.InjectionError`; nothing mislabelled is
ever returned. Scenes are built once per process and reused (a worker keeps its scenes and
their renderers across episodes).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

import sim_tasks
from sim_tasks import PinholeCamera, Scene, rollout, scene_rng
from sim_tasks.mjcf import merge_variations
from sim_tasks.outcome import outcome
from watchdog.core.episode import NOMINAL, Episode, forward_fill
from watchdog.core.errors import ConfigError

from .base import BaseInjector, InjectionError, injector_rng
from .onset import ALL_FIELDS, PHYSICAL_FIELDS, first_difference
from .registry import check_modes, make_injector

PERCEPTIONS = ("projection", "mask")

RecordCallback = Callable[[int, np.ndarray, np.ndarray], "bool | None"]

_SCENES: dict[tuple[str, str], Scene] = {}


def get_scene(task: str, embodiment: str = "gripper") -> Scene:
    """This process's scene for ``task`` on ``embodiment`` (compiled once, then reused)."""
    scene = _SCENES.get((task, embodiment))
    if scene is None:
        scene = _SCENES[task, embodiment] = sim_tasks.make_scene(task, embodiment=embodiment)
    return scene


@dataclasses.dataclass(frozen=True)
class InjectionDraw:
    """The parameters and hooks of one (seed, attempt) draw of the injectors.

    Attributes:
        plan0: The nominal plan of the episode's initial state.
        benign_params: Sampled parameters per benign variation.
        benign_callbacks: The benign variations' step callbacks.
        variation: The merged benign scene variation (None: none).
        scene: The scene built with it (by the caller's ``scene_for``).
        fail_params: The failure's sampled parameters ({} without a failure).
        fail_hooks: The failure's hooks, or None.
    """

    plan0: Any
    benign_params: dict[str, Any]
    benign_callbacks: tuple[Any, ...]
    variation: Any
    scene: Scene
    fail_params: dict[str, Any]
    fail_hooks: Any

    @property
    def plan_hook(self) -> Any:
        """The failure's plan hook, or None."""
        return None if self.fail_hooks is None else self.fail_hooks.plan_hook

    @property
    def step_callbacks(self) -> tuple[Any, ...]:
        """Every step callback of the draw, for ``rollout``: the benign variations', then the
        failure's."""
        fail = () if self.fail_hooks is None else tuple(self.fail_hooks.step_callbacks)
        return self.benign_callbacks + fail


def sample_injection(
    base: Scene,
    scene_for: Callable[[Any], Scene],
    seed: int,
    attempt: int,
    inj_f: BaseInjector | None,
    inj_b: Sequence[BaseInjector],
) -> InjectionDraw:
    """Sample every injector's params on the episode's initial state, as ``make_episode`` does.

    Shared by :func:`make_episode` and the gymnasium ``InjectFailure`` wrapper, so both draw
    the same parameters for the same (seed, attempt). Benign params are sampled first, on the
    plain scene, so they are the same with and without a failure; the failure's params are
    sampled on the scene with the benign variation (``scene_for(variation)``). Resets are cheap;
    the rollouts reset again.
    """
    base.reset(scene_rng(seed))
    plan0 = base.make_plan()
    benign_params = {
        inj.name: inj.sample(injector_rng(seed, inj.name, attempt), base, plan0.copy())
        for inj in inj_b
    }
    benign_hooks = [inj.hooks(benign_params[inj.name]) for inj in inj_b]
    if any(h.plan_hook is not None for h in benign_hooks):
        raise ConfigError("benign variations must not edit the plan")
    variation = merge_variations([h.variation for h in benign_hooks])
    scene = scene_for(variation)
    fail_params: dict[str, Any] = {}
    fail_hooks = None
    if inj_f is not None:
        scene.reset(scene_rng(seed))
        fail_params = inj_f.sample(
            injector_rng(seed, inj_f.name, attempt), scene, scene.make_plan()
        )
        fail_hooks = inj_f.hooks(fail_params)
    return InjectionDraw(
        plan0=plan0,
        benign_params=benign_params,
        benign_callbacks=tuple(cb for h in benign_hooks for cb in h.step_callbacks),
        variation=variation,
        scene=scene,
        fail_params=fail_params,
        fail_hooks=fail_hooks,
    )


def _projection(scene: Scene, ep: Episode) -> tuple[np.ndarray, np.ndarray]:
    """(T, C, 2) projected, forward-filled positions and (T, C) validity, as ``rollout`` does."""
    H, W = ep.image_size
    cam = PinholeCamera.from_mujoco(scene.model, scene.data, scene.camera_name, H, W)
    assert ep.world_positions is not None
    raw, valid = cam.project(ep.world_positions)
    return forward_fill(np.where(valid[..., None], raw, np.nan), valid), valid


def make_episode(
    task: str,
    seed: int,
    failure: str | None = None,
    benign: Sequence[str] = (),
    *,
    render: bool = False,
    video_path: str | os.PathLike[str] | None = None,
    perception: str | None = None,
    attempt: int = 0,
    image_size: tuple[int, int] = (256, 256),
    fps: float | None = None,
    episode_id: str | None = None,
    on_record: RecordCallback | None = None,
    on_frame: Callable[[int, np.ndarray, np.ndarray], None] | None = None,
    options: Mapping[str, Mapping[str, Any]] | None = None,
    check: bool = True,
    embodiment: str = "gripper",
) -> Episode:
    """Simulate one labelled episode of ``task``.

    Args:
        task: ``table_setting`` or ``conveyor_sorting``.
        seed: Scene seed (the scene's stream 0); the nominal twin uses the same seed.
        failure: A failure mode valid for ``task`` (:func:`failure_modes`), or None.
        benign: Benign variations to apply (their labels stay 0).
        render: Render RGB + masks (needed for ``video_path`` and mask perception).
        video_path: Write the episode's mp4 here (implies ``render``).
        perception: ``"projection"`` (camera projection of the true positions) or ``"mask"``
            (segmentation-mask centroids; implies ``render``); None: mask when rendering.
        attempt: Injector attempt index: attempt ``a`` draws the injectors' params from
            ``injector_rng(seed, name, a)``; the scene (and the twin) is the same for every a.
        image_size: (H, W) of the camera image.
        fps: Recording rate (None: the scene's).
        episode_id: Defaults to ``"<task>-<seed>-<mode>"``.
        on_record: Passed to ``rollout`` (online monitor: ``fn(frame, positions (C, 2),
            valid (C,)) -> stop?``). An episode stopped early keeps its true onset in
            ``meta["injection"]["onset_step"]``; if it stopped before the onset it is returned
            as nominal (labels 0), like :meth:`Episode.prefix`, and no task check is made.
        on_frame: Passed to ``rollout`` for the returned episode's rendered frames
            (``fn(frame, rgb (H, W, 3) uint8, entity_image (H, W) int32)``; needs ``render``).
        options: Per-mode injector options, e.g. ``{"misplacement": {"magnitude": (0.05, 0.08)}}``.
        check: Verify the labels: the failure changed the rollout and failed the task; nominal
            and benign episodes succeed with physics identical to the twin.
        embodiment: The robot (:data:`sim_tasks.EMBODIMENTS`).

    Returns:
        An Episode (positions (T, C, 2), valid (T, C), labels (T,) = 1 from ``onset_step`` on,
        world_positions (T, C, 3), actions (T, 5), proprio (T, 6)). ``meta["injection"]`` is
        ``{kind, onset_step, affected, params, attempt, seed, options}`` (None for
        nominal/benign episodes; ``affected``: the entity names the failure acts on, see
        ``Injector.affected``),
        ``meta["benign_params"]`` the benign variations' params, ``meta["outcome"]`` the task
        check (:func:`outcome`).

    Raises:
        UnknownNameError: unknown task or mode, or a mode not valid for ``task``.
        InjectionError: ``check`` failed; ``err.retry`` says whether a new attempt (injector
            params) or a new scene seed is needed.
    """
    perception, render = _perception(perception, render, video_path)
    failures, benigns, inj_f, inj_b = _injectors(task, failure, benign, options or {})
    base = get_scene(task, embodiment)
    draw = sample_injection(base, base.with_variation, seed, attempt, inj_f, inj_b)
    mode = failures[0] if failures else ("+".join(benigns) or NOMINAL)
    eid = episode_id or f"{task}-{seed}-{mode}"
    kw: dict[str, Any] = {"image_size": image_size, "fps": fps, "episode_id": eid}
    # a benign variation that changes physics (object_size) has no physically identical twin
    visual = bool(inj_b) and not any(inj.changes_physics for inj in inj_b)
    twin, twin_ok = _roll_twin(base, draw, seed, inj_f is not None, check and visual, kw)
    ep = rollout(
        draw.scene,
        seed,
        render=render,
        video_path=video_path,
        plan_hook=draw.plan_hook,
        step_callbacks=draw.step_callbacks,
        on_record=on_record,
        on_frame=on_frame,
        **kw,
    )
    changes, meta = _observe(draw, ep, render, perception)
    stopped = meta.get("stopped_at_frame") is not None
    onset: int | None = None
    if inj_f is not None:
        assert twin is not None
        cmp = ep.replace(**changes) if changes else ep
        onset = _onset(draw, inj_f, cmp, twin, perception, stopped, seed, kw)
        meta["injection"] = _injection_meta(inj_f, draw.fail_params, onset, ep, attempt, seed, eid)
        if onset is None or (onset >= ep.T and not stopped):
            raise InjectionError(
                f"{eid}: {inj_f.name} injection (attempt {attempt}) did not change the rollout",
                reason=f"{inj_f.name}: no departure from the nominal twin",
                retry="injector",
            )
    else:
        meta["injection"] = None
    out = _labelled(ep, changes, meta, benigns, failures, onset)
    if check and not stopped:
        _verify(out, twin, inj_f, draw.fail_params, inj_b, draw.benign_params, twin_ok)
    return out


def _perception(
    perception: str | None, render: bool, video_path: str | os.PathLike[str] | None
) -> tuple[str, bool]:
    """The perception (default: mask when rendering) and whether to render (a video or mask
    perception needs frames)."""
    if perception is None:
        perception = "mask" if (render or video_path is not None) else "projection"
    if perception not in PERCEPTIONS:
        raise ConfigError(f"perception {perception!r}: choose one of {', '.join(PERCEPTIONS)}")
    return perception, bool(render or video_path is not None or perception == "mask")


def _injectors(
    task: str,
    failure: str | None,
    benign: Sequence[str],
    options: Mapping[str, Mapping[str, Any]],
) -> tuple[list[str], list[str], BaseInjector | None, list[BaseInjector]]:
    """The checked failure and benign mode names and their injectors (with their options)."""
    failures = check_modes(task, [failure] if failure else [], "failure")
    benigns = check_modes(task, list(benign), "benign")
    inj_f: BaseInjector | None = (
        make_injector(failures[0], task, **options.get(failures[0], {})) if failures else None
    )
    inj_b = [make_injector(b, task, **options.get(b, {})) for b in benigns]
    return failures, benigns, inj_f, inj_b


def _roll_twin(
    base: Scene,
    draw: InjectionDraw,
    seed: int,
    injected: bool,
    benign_check: bool,
    kw: Mapping[str, Any],
) -> tuple[Episode | None, bool | None]:
    """The nominal twin and (with a failure) whether it succeeds at its task.

    With a failure: the same scene, seed and benign variation without the failure (the onset
    is the departure from it). Benign only (and checked): the plain nominal episode, which the
    variation must leave physically bit-identical (it is visual only). Otherwise no twin.
    """
    if injected:
        twin = rollout(draw.scene, seed, step_callbacks=draw.benign_callbacks, **kw)
        # the outcome reads the scene's final state: before the scene moves on
        return twin, outcome(draw.scene, twin, draw.plan0)["task_success"]
    if benign_check:
        return rollout(base, seed, **kw), None
    return None, None


def _observe(
    draw: InjectionDraw, ep: Episode, render: bool, perception: str
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The episode's changes (projected positions, with projection perception on a rendered
    rollout) and its meta with the task outcome, benign params and perception; both read the
    scene's state right after the rollout."""
    meta = dict(ep.meta)
    changes: dict[str, Any] = {}
    if render and perception == "projection":
        pos, valid = _projection(draw.scene, ep)
        changes.update(positions=pos, valid=valid)
        meta["positions_source"] = "projection"
    meta["outcome"] = outcome(draw.scene, ep, draw.plan0)
    meta["benign_params"] = draw.benign_params
    meta["perception"] = perception
    return changes, meta


def _onset(
    draw: InjectionDraw,
    inj_f: BaseInjector,
    cmp: Episode,
    twin: Episode,
    perception: str,
    stopped: bool,
    seed: int,
    kw: Mapping[str, Any],
) -> int | None:
    """The failure's onset: the first step at which ``cmp`` (the injected episode as labelled)
    departs from the nominal twin (None: never)."""
    if not stopped:
        fields = ALL_FIELDS if perception == "projection" else PHYSICAL_FIELDS
        return first_difference(cmp, twin, fields)
    # a safe-stopped live episode may end before the departure: take the onset from
    # the full injected rollout (physics only), whose prefix the live episode is
    assert draw.fail_hooks is not None
    full = rollout(
        draw.scene,
        seed,
        plan_hook=draw.fail_hooks.plan_hook,
        step_callbacks=draw.benign_callbacks + inj_f.hooks(draw.fail_params).step_callbacks,
        **kw,
    )
    if first_difference(cmp, full.prefix(cmp.T), PHYSICAL_FIELDS) is not None:
        raise RuntimeError(f"{kw['episode_id']}: the live rollout is not a prefix of the full one")
    return first_difference(full, twin, ALL_FIELDS)


def _injection_meta(
    inj_f: BaseInjector,
    params: dict[str, Any],
    onset: int | None,
    ep: Episode,
    attempt: int,
    seed: int,
    eid: str,
) -> dict[str, Any]:
    """``meta["injection"]``: kind, onset, affected entities, params, attempt, seed, options."""
    return {
        "kind": inj_f.name,
        "onset_step": onset,
        "affected": _affected(inj_f, params, ep.entity_names, eid),
        "params": params,
        "attempt": int(attempt),
        "seed": int(seed),
        "options": {k: list(v) if isinstance(v, tuple) else v for k, v in inj_f.config.items()},
    }


def _labelled(
    ep: Episode,
    changes: dict[str, Any],
    meta: dict[str, Any],
    benigns: Sequence[str],
    failures: Sequence[str],
    onset: int | None,
) -> Episode:
    """The returned episode: ``changes``, its meta and benign variations, and labels 1 from
    the onset on (none when it stopped before the onset)."""
    changes["meta"] = meta
    changes["benign"] = tuple(benigns)
    if onset is not None and onset < ep.T:
        labels = (np.arange(ep.T) >= onset).astype(np.int8)
        changes.update(failure=failures[0], onset_step=onset, labels=labels)
    return ep.replace(**changes)


def _affected(
    inj: BaseInjector, params: Mapping[str, Any], entity_names: Sequence[str], eid: str
) -> list[str]:
    """``inj.affected(params)``, checked to name entities of the episode (localisation truth)."""
    names = inj.affected(params)
    unknown = [n for n in names if n not in entity_names]
    if unknown or len(set(names)) != len(names):
        raise ConfigError(
            f"{eid}: {inj.name} names affected entities {names}, which are not distinct "
            f"entities of the episode {list(entity_names)}"
        )
    return names


def _verify(
    ep: Episode,
    twin: Episode | None,
    inj_f: BaseInjector | None,
    fail_params: Mapping[str, Any],
    inj_b: Sequence[BaseInjector],
    benign_params: Mapping[str, Mapping[str, Any]],
    twin_ok: bool | None,
) -> None:
    """Raise :class:`InjectionError` unless ``ep``'s labels are right (see ``make_episode``)."""
    eid = ep.episode_id
    if inj_f is None:
        # nominal / benign: same physics as the twin (benign = visual only) and task success
        if twin is not None and first_difference(ep, twin, PHYSICAL_FIELDS) is not None:
            raise InjectionError(
                f"{eid}: benign variation changed the physics",
                reason="benign: physics differs from the nominal twin",
                retry="injector",
            )
        if not ep.meta["outcome"]["task_success"]:
            raise InjectionError(
                f"{eid}: the nominal episode fails its task ({ep.meta['outcome']['breakdown']})",
                reason="nominal: task failed",
                retry="scene",
            )
        for inj in inj_b:
            why = inj.check(ep, benign_params[inj.name])
            if why is not None:
                raise InjectionError(f"{eid}: {why}", reason=why, retry="injector")
        return
    if twin_ok is False:  # the scene fails even without the injection: its labels mean nothing
        raise InjectionError(
            f"{eid}: the nominal twin fails its task",
            reason="nominal twin: task failed",
            retry="scene",
        )
    if ep.meta["outcome"]["task_success"]:
        raise InjectionError(
            f"{eid}: {inj_f.name} injection left the task successful",
            reason=f"{inj_f.name}: task still succeeded",
            retry="injector",
        )
    why = inj_f.check(ep, fail_params)
    if why is not None:
        raise InjectionError(f"{eid}: {why}", reason=why, retry="injector")
