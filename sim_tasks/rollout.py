"""Run a scene's scripted plan and record an :class:`~watchdog.core.episode.Episode`.

Rollout loop, per control step ``k`` (``scene.control_dt`` apart)::

    record a frame if one is due     (at k = 0 and then every 1/fps s)
    a = controller.command(k)        (the scripted expert's command, or a policy's action)
    apply_command(gripper, a)        (mocap pose, finger command, weld on closure / release)
    for cb in step_callbacks: cb(k, ctx)
    scene.step()                     (control_substeps physics steps)

It stops ``scene.settle_s`` after the controller is done (or at ``scene.max_duration_s``) and
always records the final state as the last frame.

The loop lives in :class:`Simulation`, one control step per :meth:`Simulation.act` call, so
:func:`rollout` (the scripted expert's actions) and the Gymnasium environments of
:mod:`sim_tasks.envs` (any policy's actions) run the very same code: an environment driven by
``ExpertPolicy`` reproduces ``rollout``'s episodes bit for bit.

Hooks for failure injectors and benign variations (none of them needs a scene edit):

* ``plan_hook(plan, scene) -> Plan | None``: edit or replace the nominal plan before it runs
  (misplacement, swap, missed object, order violation, wrong bin; see :mod:`sim_tasks.plan`).
* ``step_callbacks``: ``cb(step, ctx)`` every control step, after the controller and before the
  physics; ``ctx`` is a :class:`StepContext` (``ctx.phase``, ``ctx.controller.drop()``,
  ``ctx.mark(...)``, ``ctx.model`` / ``ctx.data``).
* ``variation``: a :class:`~sim_tasks.mjcf.SceneVariation` (distractor, camera_shift, lighting);
  the scene is rebuilt with it (cached).
* ``cameras`` / ``track_camera`` (issue 18 item 4): render several views per recorded frame,
  one mp4 each (``video_path={view: path}``), and take the positions from any of them
  (``scene.views()``; the default is ``scene.camera_name``, ``main``, alone).
* ``on_record(frame, positions (C, 2), valid (C,)) -> bool | None``: called right after each
  recorded frame with that frame's observation (for an online monitor); returning True stops
  the rollout there (safe stop) and the Episode holds the frames recorded so far.

Randomness: the scene samples only from ``scene_rng(seed)`` (stream 0 of ``seed``). Injectors
must draw their own parameters from another stream, e.g. ``np.random.default_rng([seed, 1])``,
so the scene's episode is the same with and without them.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from watchdog.core.episode import Episode, forward_fill
from watchdog.core.errors import ConfigError, NotAvailableError
from watchdog.io.video import VideoWriter

from .camera import PinholeCamera
from .controller import PhaseInfo, ScriptedController, apply_command
from .embodiments.base import subtree_bodies
from .errors import SimError
from .mjcf import SceneVariation
from .plan import Plan
from .render import FrameRenderer
from .scene import Scene

SCENE_STREAM = 0  # scene sampling uses np.random.default_rng([seed, SCENE_STREAM])


def scene_rng(seed: int) -> np.random.Generator:
    """The generator a rollout gives ``scene.reset`` for ``seed``."""
    return np.random.default_rng([int(seed), SCENE_STREAM])


@dataclasses.dataclass
class StepContext:
    """What a step callback sees (and may act on) at a control step.

    Attributes:
        scene: The scene (``scene.model`` / ``scene.data`` are the live physics).
        controller: The scripted controller (``phase``, ``holding``, ``drop()``, ``plan``).
        frame: Index of the next frame to be recorded: an action now shows from this frame on.
        events: The episode's event log (also ``meta["events"]``).
    """

    scene: Scene
    controller: ScriptedController
    frame: int
    events: list[dict[str, Any]]
    step: int = 0

    @property
    def model(self) -> Any:
        return self.scene.model

    @property
    def data(self) -> Any:
        return self.scene.data

    @property
    def time(self) -> float:
        return float(self.scene.data.time)

    @property
    def phase(self) -> PhaseInfo:
        return self.controller.phase

    def mark(self, event: str, **info: Any) -> None:
        """Log an event (e.g. an injection) with this step and frame; ``info`` must be JSON-able."""
        self.events.append({"step": self.step, "frame": self.frame, "event": event, **info})


StepCallback = Callable[[int, StepContext], None]
PlanHook = Callable[[Plan, Scene], "Plan | None"]
FrameCallback = Callable[[int, np.ndarray, np.ndarray], None]
RecordCallback = Callable[[int, np.ndarray, np.ndarray], "bool | None"]
PathLike = str | os.PathLike[str]
VideoPaths = PathLike | Mapping[str, PathLike]

_RENDERERS: dict[tuple[int, str], tuple[Any, FrameRenderer]] = {}
_MAX_RENDERERS = 8  # a few scenes' views (each holds a GL context with the model's meshes)


def _renderer(
    scene: Scene, height: int, width: int, shadows: bool, camera: str | None = None
) -> FrameRenderer:
    """The renderer of one of the scene's MJCF cameras (default: ``scene.camera_name``),
    created once per (model, camera, size, shadows) and reused."""
    camera = scene.camera_name if camera is None else camera
    key = (id(scene.model), camera)
    hit = _RENDERERS.get(key)
    if hit is not None:
        model, r = hit
        if model is scene.model and (r.height, r.width) == (height, width) and r.shadows == shadows:
            return r
        _RENDERERS.pop(key)
        r.close()
    r = FrameRenderer(
        scene.model,
        camera,
        height,
        width,
        geom_entities(scene),
        len(scene.entity_names),
        shadows=shadows,
    )
    if len(_RENDERERS) >= _MAX_RENDERERS:  # free contexts of scenes that are probably gone
        old_key = next(iter(_RENDERERS))
        _RENDERERS.pop(old_key)[1].close()
    _RENDERERS[key] = (scene.model, r)
    return r


def geom_entities(scene: Scene) -> np.ndarray:
    """(ngeom,) entity index per geom, -1 for none (scenery, arm links: they occlude).

    An object's entity owns its body's geoms; an end effector's owns every geom in the subtree
    of its ``hand.entity_root_bodies`` body (fingers, palm or gripper housing).
    """
    model = scene.model
    geom_entity = np.full(model.ngeom, -1, dtype=np.int32)
    entity_of_body = {int(model.body(o).id): i for i, o in enumerate(scene.objects)}
    n_obj = len(scene.objects)
    for k, root in enumerate(scene.gripper.entity_root_bodies):
        for b in subtree_bodies(model, int(root)):
            entity_of_body.setdefault(b, n_obj + k)
    for g in range(model.ngeom):
        geom_entity[g] = entity_of_body.get(int(model.geom_bodyid[g]), -1)
    return geom_entity


VIDEO_QUEUE_FRAMES = 8  # frames the encoder thread may lag behind the renderer (0: inline)


def _video_writer(path: str, height: int, width: int, fps: float) -> VideoWriter:
    """The episode's streaming mp4 writer (opened; the file is renamed into place at close)."""
    # ultrafast x264 in ffmpeg's own process, fed from the writer's thread: the renderer hands
    # a frame over and goes on while the pipe waits for ffmpeg (scripts/bench_sim.py measures
    # both against the raw limit; the settings, and so the bytes, are those of the inline pipe)
    writer = VideoWriter(
        path, (height, width), fps, crf=18, preset="ultrafast", threads=1,
        queue_size=VIDEO_QUEUE_FRAMES,
    )  # fmt: skip
    try:
        return writer.open()
    except NotAvailableError as exc:
        raise SimError(f"video_path={path!r}: {exc}") from None


def _show(video_path: VideoPaths) -> str:
    if isinstance(video_path, Mapping):
        return repr({k: os.fspath(v) for k, v in video_path.items()})
    return repr(os.fspath(video_path))


def _views(
    scene: Scene,
    cameras: Sequence[str] | None,
    track_camera: str | None,
    video_path: VideoPaths | None,
) -> tuple[str, tuple[str, ...], dict[str, str]]:
    """The track camera, the recorded views and their mp4 paths (view -> path), checked.

    Raises:
        SimError: an unknown view (the message lists the scene's views).
        ConfigError: repeated views, no view, or a mapping naming views not recorded, or one
            path for several views.
    """
    track = scene.camera_name if track_camera is None else track_camera
    scene.view_camera(track)
    if isinstance(video_path, Mapping):
        paths = {str(k): os.fspath(v) for k, v in video_path.items()}
        views = tuple(paths) if cameras is None else tuple(cameras)
        extra = sorted(set(paths) - set(views))
        if extra:
            raise ConfigError(
                f"rollout: video_path names views {extra} not in cameras {list(views)}"
            )
    else:
        views = (track,) if cameras is None else tuple(cameras)
        paths = {}
        if video_path is not None:
            if len(views) != 1:
                raise ConfigError(
                    f"rollout: cameras={list(views)} need a video_path mapping view -> mp4 path, "
                    f"got one path {_show(video_path)}"
                )
            paths = {views[0]: os.fspath(video_path)}
    if not views or len(set(views)) != len(views):
        raise ConfigError(f"rollout: cameras must be distinct view names, got {list(views)}")
    for v in views:
        scene.view_camera(v)
    return track, views, paths


def rollout(
    scene: Scene,
    seed: int,
    *,
    render: bool = False,
    image_size: tuple[int, int] = (256, 256),
    fps: float | None = None,
    video_path: VideoPaths | None = None,
    plan_hook: PlanHook | None = None,
    step_callbacks: Sequence[StepCallback] = (),
    variation: SceneVariation | None = None,
    on_frame: FrameCallback | None = None,
    shadows: bool = False,
    min_mask_pixels: int = 4,
    max_frames: int | None = None,
    episode_id: str | None = None,
    on_record: RecordCallback | None = None,
    embodiment: str | None = None,
    cameras: Sequence[str] | None = None,
    track_camera: str | None = None,
) -> Episode:
    """Simulate one episode of ``scene`` and record it.

    Args:
        scene: A scene instance (reused across episodes; its model is compiled once).
        seed: Episode seed; the same seed and no hooks give bit-identical arrays.
        render: Render RGB + segmentation; positions are then mask centroids, validity is
            "mask has >= ``min_mask_pixels`` pixels" (occluded entities are forward-filled).
            Without rendering, positions are camera projections of the world positions and
            validity is "projects inside the image".
        image_size: (H, W) of the camera image, pixels.
        fps: Recording rate; None for ``scene.default_fps``. Frames are taken at the first
            control step at or after each 1/fps instant (exact when fps divides the 60 Hz
            control rate: 15, 20, 30, 60).
        video_path: Write the RGB frames to this mp4 (needs ``render=True``), or, recording
            several views, a mapping view -> mp4 path (one video per view).
        plan_hook: ``hook(plan, scene)`` may edit the plan in place or return a new one.
        step_callbacks: ``cb(step, ctx)`` called every control step (see :class:`StepContext`).
        variation: Build the scene with these benign model changes.
        on_frame: ``fn(frame_index, rgb (H, W, 3) uint8, entity_image (H, W) int32)`` for each
            rendered frame (the arrays are reused: copy what you keep).
        shadows: Render shadows (shadow map 1024).
        min_mask_pixels: Smallest mask that counts as a valid observation.
        max_frames: Stop after this many frames (previews, quick tests); ``meta["truncated"]``.
        episode_id: Defaults to ``"<scene>-<seed>"``.
        on_record: ``fn(frame_index, positions (C, 2) float64, valid (C,) bool)`` called right
            after each recorded frame, in order, with the values the returned Episode holds at
            that frame: valid entries are exact; an invalid entry holds the entity's last valid
            position, or the zero placeholder before its first valid frame (the one causal fill
            rule, :func:`watchdog.core.episode.forward_fill`; the Episode holds the same values).
            Returning True stops the rollout right there (safe stop): the Episode then ends with
            that frame, ``meta["truncated"]`` and ``meta["stopped_at_frame"]`` are set, and the
            final-state record is skipped.
        embodiment: Run on this robot (a registered name; the scene is rebuilt for it, cached);
            None keeps the scene's own (``"gripper"`` unless built otherwise).
        cameras: The views to render each recorded frame (names from ``scene.views()``:
            ``main``/``top``, ``front``, ALOHA's ``left_wrist``/``right_wrist``); None: the
            keys of a ``video_path`` mapping, else the track camera alone. Needs ``render``.
        track_camera: The view whose masks (or projection, without rendering) give the
            positions, and whose :class:`PinholeCamera` is ``meta["camera"]``; None:
            ``scene.camera_name``. A wrist camera moves: its projection is taken per frame.
            With either argument (or a ``video_path`` mapping) given, ``meta["cameras"]``,
            ``meta["track_camera"]`` and ``meta["videos"]`` (view -> path) record the set-up;
            an unknown view is a one-line :class:`SimError` listing the scene's views.

    Returns:
        A nominal Episode: positions (T, C, 2), valid (T, C), world_positions (T, C, 3),
        actions (T, A) and proprio (T, P), the robot's own command and state (mocap gripper:
        A = 5 [mocap xyz, yaw, finger opening cmd], P = 6 [palm xyz, yaw, finger opening,
        holding]; arms: joint targets and joint positions), named in ``meta["action_names"]``
        and ``meta["proprio_names"]``; ``meta`` holds the embodiment, camera, sampled params,
        plan, events, success and the positions' source.
    """
    sim = Simulation(
        scene,
        seed,
        render=render,
        image_size=image_size,
        fps=fps,
        video_path=video_path,
        plan_hook=plan_hook,
        step_callbacks=step_callbacks,
        variation=variation,
        on_frame=on_frame,
        shadows=shadows,
        min_mask_pixels=min_mask_pixels,
        max_frames=max_frames,
        episode_id=episode_id,
        on_record=on_record,
        embodiment=embodiment,
        cameras=cameras,
        track_camera=track_camera,
    )
    try:
        while not sim.finished:
            assert sim.expert_action is not None  # set whenever the episode goes on
            sim.act(sim.expert_action)
        return sim.episode()
    finally:
        sim.close()


class Simulation:
    """One episode of a scene, advanced one control step at a time (the rollout loop).

    Construction validates the arguments (as :func:`rollout` documents them), resets the scene
    from ``scene_rng(seed)``, applies the plan hook, starts the scripted controller and records
    frame 0. Then, until :attr:`finished`, each :meth:`act` applies one (5,) command with the
    grasp rule, runs the step callbacks and the physics, and records the next frame when one is
    due. :meth:`episode` records the final state and returns the Episode.

    Attributes:
        scene: The scene (with the variation applied).
        controller: The scripted controller; it runs every step, whoever acts, so
            :attr:`expert_action` and ``controller.phase`` are always the expert's.
        expert_action: (5,) the scripted expert's command for the current step (None once
            finished).
        step: The control step the next :meth:`act` simulates.
        frame: Frames recorded so far.
        recorded: Whether the last :meth:`act` (or the construction) recorded a frame.
        last_observation: (positions (C, 2), valid (C,)) of the last recorded frame, causally
            filled as ``on_record`` sees it (camera projection, or mask centroids when rendering).
        finished: The episode is over (settled, time or frame limit, or a safe stop).
        truncated: It ended without the controller settling (limit or safe stop).
        track_camera: The view giving the positions (``camera`` is its PinholeCamera).
        cameras: The views rendered each recorded frame (one render per MJCF camera; an
            alias such as ``top`` shares ``main``'s render and writes the same frames).
    """

    def __init__(
        self,
        scene: Scene,
        seed: int,
        *,
        render: bool = False,
        image_size: tuple[int, int] = (256, 256),
        fps: float | None = None,
        video_path: VideoPaths | None = None,
        plan_hook: PlanHook | None = None,
        step_callbacks: Sequence[StepCallback] = (),
        variation: SceneVariation | None = None,
        on_frame: FrameCallback | None = None,
        shadows: bool = False,
        min_mask_pixels: int = 4,
        max_frames: int | None = None,
        episode_id: str | None = None,
        on_record: RecordCallback | None = None,
        embodiment: str | None = None,
        cameras: Sequence[str] | None = None,
        track_camera: str | None = None,
    ) -> None:
        H, W = (int(v) for v in image_size)
        if H <= 0 or W <= 0 or H > 640 or W > 640:
            raise ConfigError(
                f"rollout: image_size {tuple(image_size)} must be within 1..640 pixels"
            )
        fps = float(scene.default_fps if fps is None else fps)
        if not (math.isfinite(fps) and 0 < fps <= 1.0 / scene.control_dt + 1e-9):
            raise ConfigError(f"rollout: fps {fps} must be in (0, {1.0 / scene.control_dt:g}]")
        if video_path is not None and not render:
            raise ConfigError(f"rollout: video_path={_show(video_path)} needs render=True")
        if cameras is not None and not render:
            raise ConfigError(f"rollout: cameras={list(cameras)} needs render=True")
        if max_frames is not None and max_frames < 1:
            raise ConfigError(f"rollout: max_frames must be >= 1, got {max_frames}")
        if min_mask_pixels < 1:
            raise ConfigError(f"rollout: min_mask_pixels must be >= 1, got {min_mask_pixels}")
        scene = scene.with_embodiment(embodiment)
        if variation is not None:
            scene = scene.with_variation(variation)
        self.scene, self.seed, self.fps, self.image_size = scene, int(seed), fps, (H, W)
        self._render, self._min_mask, self._max_frames = render, min_mask_pixels, max_frames
        self._episode_id, self._on_record, self._on_frame = episode_id, on_record, on_frame
        self._callbacks = tuple(step_callbacks)
        self._video_path = (
            None if video_path is None or isinstance(video_path, Mapping) else os.fspath(video_path)
        )
        self.track_camera, self.cameras, self._video_paths = _views(
            scene, cameras, track_camera, video_path
        )
        # the set-up is recorded only when asked for: default episodes keep their meta
        self._views_meta = (
            cameras is not None or track_camera is not None or isinstance(video_path, Mapping)
        )

        self.params = scene.reset(scene_rng(seed))
        plan = scene.make_plan()
        if plan_hook is not None:
            edited = plan_hook(plan, scene)
            plan = plan if edited is None else edited
            if not isinstance(plan, Plan):
                raise SimError(f"plan_hook returned {type(plan).__name__}, expected Plan or None")
        plan.validate(scene.objects)
        self.plan = plan

        self.controller = ScriptedController(scene, plan)
        self.events = self.controller.events
        self.ctx = StepContext(scene, self.controller, 0, self.events)
        track_cam = scene.view_camera(self.track_camera)
        self.camera = dataclasses.replace(
            PinholeCamera.from_mujoco(scene.model, scene.data, track_cam, H, W),
            name=self.track_camera,
        )
        self._moving = scene.view_is_moving(self.track_camera)  # a wrist camera: per-frame pose
        self._projected: list[tuple[np.ndarray, np.ndarray]] = []
        self._renderer = _renderer(scene, H, W, shadows, track_cam) if render else None
        # one render per MJCF camera and frame, its frame written to every view it renders
        # (``top`` is an alias of ``main``): the track camera's writers, then the others'
        self._writers: list[VideoWriter] = []
        self._others: list[tuple[FrameRenderer, list[VideoWriter]]] = []
        by_camera: dict[str, list[VideoWriter]] = {}
        try:
            for view in self.cameras if render else ():
                path = self._video_paths.get(view)
                group = by_camera.setdefault(scene.view_camera(view), [])
                if path is not None:
                    group.append(_video_writer(path, H, W, fps))
            self._writers = by_camera.pop(track_cam, [])
            for cam, writers in by_camera.items():
                self._others.append((_renderer(scene, H, W, shadows, cam), writers))
        except BaseException:  # a writer failed to open: close those already open
            for w in [*self._writers, *(w for ws in by_camera.values() for w in ws)]:
                w.close()
            raise

        self._world: list[np.ndarray] = []
        self._mask_xy: list[np.ndarray] = []
        self._mask_n: list[np.ndarray] = []
        self._actions: list[np.ndarray] = []
        self._proprio: list[np.ndarray] = []
        self._last_seen = np.zeros((len(scene.entity_names), 2))  # causal forward fill
        self.last_observation: tuple[np.ndarray, np.ndarray] | None = None

        dt = scene.control_dt
        self._max_steps = round(scene.max_duration_s / dt)
        self._settle_steps = round(scene.settle_s / dt)
        self._done_at: int | None = None
        self.step = 0
        self.frame = 0
        self._steps_done = 0  # control steps simulated so far
        self._stamped = 0  # events[:stamped] carry their frame index
        self.truncated = True
        self.stopped_at: int | None = None  # frame at which on_record (or stop()) stopped it
        self.finished = False
        self.recorded = False
        self.expert_action: np.ndarray | None = None
        self._episode: Episode | None = None
        self._begin_step()

    # ----------------------------------------------------------------- the loop
    def _begin_step(self) -> None:
        """Start control step ``self.step``: record a frame if one is due, ask the expert."""
        self.recorded = False
        if self.step >= self._max_steps:
            self.finished = True
            return
        if self.step * self.scene.control_dt >= self.frame / self.fps - 1e-9:
            if self._max_frames is not None and self.frame >= self._max_frames - 1:
                self.finished = True  # the final record is frame max_frames - 1
                return
            stop = self._record()
            self.recorded = True
            self.frame += 1
            if stop:
                self.stopped_at = self.frame - 1
                self.finished = True
                return
        self.expert_action = self.controller.command(self.step)

    def act(self, action: np.ndarray) -> None:
        """Simulate the current control step under ``action`` ((5,) mocap xyz, yaw, opening)."""
        if self.finished:
            raise SimError("Simulation.act: the episode is finished")
        step = self.step
        self.ctx.frame, self.ctx.step = self.frame, step
        self.controller.applied(apply_command(self.scene.gripper, action))
        for cb in self._callbacks:
            cb(step, self.ctx)
        while self._stamped < len(self.events):  # stamp events with the first frame showing them
            self.events[self._stamped].setdefault("frame", self.frame)
            self._stamped += 1
        self.scene.step()
        self._steps_done = step + 1
        self.expert_action = None
        if self.controller.done:
            if self._done_at is None:
                self._done_at = step
            elif step - self._done_at >= self._settle_steps:
                self.truncated = False
                self.finished = True
                return
        self.step = step + 1
        self._begin_step()

    @property
    def n_recorded(self) -> int:
        """Frames recorded so far (the final-state record included once finished)."""
        return len(self._world)

    def last_record(self) -> dict[str, np.ndarray]:
        """The physical arrays of the last recorded frame: world_positions (C, 3), actions (5,),
        proprio (6,)."""
        return {
            "world_positions": self._world[-1],
            "actions": self._actions[-1],
            "proprio": self._proprio[-1],
        }

    def stop(self) -> None:
        """Safe stop at the last recorded frame (as ``on_record`` returning True does)."""
        if not self.finished:
            self.stopped_at = self.frame - 1
            self.finished = True

    def _record(self) -> bool:
        """Record one frame; True when ``on_record`` asks to stop."""
        scene = self.scene
        self._world.append(scene.observe())
        self._actions.append(scene.gripper.action())
        self._proprio.append(scene.gripper.proprio())
        renderer = self._renderer
        if renderer is not None:
            renderer.update(scene.data)
            rgb = renderer.render_rgb()
            cent, counts, ent_img = renderer.entity_centroids(with_image=self._on_frame is not None)
            self._mask_xy.append(cent)
            self._mask_n.append(counts)
            for writer in self._writers:
                writer.write(rgb)
            for other, writers in self._others:
                other.update(scene.data)
                view_rgb = other.render_rgb()
                for writer in writers:
                    writer.write(view_rgb)
            if self._on_frame is not None:
                assert ent_img is not None
                self._on_frame(len(self._world) - 1, rgb, ent_img)
            raw_f, valid_f = self._mask_xy[-1], self._mask_n[-1] >= self._min_mask
        else:
            # (C, 3) @ (3, 3) per frame: numpy's matmul runs the same kernel per 2-D slice as
            # the episode-wide projection in episode(), so the values agree bit for bit
            raw_f, valid_f = self._camera_now().project(self._world[-1])
            if self._moving:
                self._projected.append((raw_f, valid_f))
        self._last_seen[valid_f] = raw_f[valid_f]
        self.last_observation = (self._last_seen.copy(), valid_f.copy())
        if self._on_record is None:
            return False
        return bool(self._on_record(len(self._world) - 1, *self.last_observation))

    # ----------------------------------------------------------------- the result
    def _camera_now(self) -> PinholeCamera:
        """The track camera at the current state (a fixed camera's never changes)."""
        if not self._moving:
            return self.camera
        scene, (H, W) = self.scene, self.image_size
        cam = scene.view_camera(self.track_camera)
        pose = PinholeCamera.from_mujoco(scene.model, scene.data, cam, H, W)
        return dataclasses.replace(pose, name=self.track_camera)

    def close(self) -> None:
        """Close the video writers (idempotent)."""
        writers = self._writers + [w for _, ws in self._others for w in ws]
        self._writers, self._others = [], []
        for writer in writers:
            writer.close()

    def episode(self) -> Episode:
        """Finish (final-state record unless safe-stopped) and return the Episode.

        Call once :attr:`finished`; later calls return the same Episode.
        """
        if self._episode is not None:
            return self._episode
        if not self.finished:
            raise SimError("Simulation.episode: the episode is not finished")
        if self.stopped_at is None:
            self._record()  # the final state
            self.recorded = True
        for ev in self.events:
            ev.setdefault("frame", self.frame)
        self.close()
        self._episode = self._build()
        return self._episode

    def _build(self) -> Episode:
        scene, (H, W) = self.scene, self.image_size
        world_a = np.stack(self._world)  # (T, C, 3)
        if self._renderer is not None:
            raw = np.stack(self._mask_xy)  # (T, C, 2), NaN where empty
            valid = np.stack(self._mask_n) >= self._min_mask  # (T, C)
            source = "mask"
        elif self._moving:  # each frame through the camera's pose at that frame
            raw = np.stack([p for p, _ in self._projected])
            valid = np.stack([v for _, v in self._projected])
            source = "projection"
        else:
            raw, valid = self.camera.project(world_a)  # (T, C, 2), (T, C)
            source = "projection"
        positions = forward_fill(np.where(valid[..., None], raw, np.nan), valid)
        breakdown = scene.success_breakdown()
        meta = {
            "positions_source": source,
            "camera": self.camera.to_json(),
            "params": self.params,
            "plan": self.plan.to_json(),  # as it stood at the end (step callbacks may edit it)
            "events": self.events,
            "success": all(breakdown.values()),
            "success_breakdown": breakdown,
            "class_names": list(scene.class_names),
            "control_dt": scene.control_dt,
            "timestep": scene.timestep,
            "control_steps": self._steps_done,
            "truncated": self.truncated,
            "stopped_at_frame": self.stopped_at,
            "variation": None if scene.variation is None else scene.variation.to_json(),
            "min_mask_pixels": self._min_mask if self._render else None,
            "video_path": self._video_path,
            "embodiment": scene.embodiment.name,
            "action_names": list(scene.embodiment.action_names),
            "proprio_names": list(scene.embodiment.proprio_names),
        }
        if self._views_meta:
            meta["cameras"] = list(self.cameras) if self._render else []
            meta["track_camera"] = self.track_camera
            meta["videos"] = dict(self._video_paths)
        return Episode(
            task=scene.name,
            entity_names=scene.entity_names,
            entity_classes=np.asarray(scene.entity_classes),
            positions=positions,
            valid=valid,
            labels=np.zeros(len(self._world), dtype=np.int8),
            image_size=(H, W),
            fps=self.fps,
            benign=() if scene.variation is None else scene.variation.names(),
            seed=self.seed,
            episode_id=self._episode_id or f"{scene.name}-{self.seed}",
            meta=meta,
            world_positions=world_a,
            actions=np.stack(self._actions),
            proprio=np.stack(self._proprio),
        )
