"""``watchdog generate``: simulated datasets of nominal, benign and failure episodes.

Layout of a dataset directory ``DIR``::

    train.h5        nominal expert episodes (n_train)
    calib.h5        nominal episodes (n_calib), for conformal calibration
    test.h5         n_test_per_mode each of: nominal, every benign variation, every failure mode
    manifest.json   one row per episode (split, index, id, failure, benign, onset, affected
                    entities, seed, digest, attempts, ...), the generation config and the
                    resampling statistics
    videos/<split>/<episode_id>.mp4      with --video; meta["video"] is this path relative to DIR
    videos/<split>/<episode_id>.<view>.mp4   with --cameras (several views, issue 18 item 4): one
                                        per view; meta["videos"] = {view: path}, meta["video"]
                                        the track camera's (when recorded)
    /episodes/<NNNNNN>/ground_truth     in each split file, whenever frames are rendered (--video
                                        or mask perception): frame-0 mask boxes, per-step mask
                                        centroids and validity
                                        (:mod:`watchdog.perception.groundtruth`); the tracker
                                        comparison reads it instead of replaying the simulator
    .work/          only while generating (per-episode shards; removed when complete)

Seeds: episode ``k`` of mode ``m`` in split ``s`` gets the scene seed
``SeedSequence([seed, split_code(s), crc32(m), k, reroll]).generate_state(1)[0]`` (``reroll`` is 0
unless the scene had to be redrawn, see below). It depends on nothing else, so the number of
workers, the executor, the order of completion, and the other modes' counts never change an
episode; the test episodes of different modes use different scenes.

Labels are never wrong: :func:`failure_injectors.make_episode` checks every episode (failure
episodes depart from their nominal twin and fail the task; nominal and benign ones succeed
with physics identical to the twin). A failed check is resampled: first new injector params
(attempts 1, 2, ... of the injector's own rng stream, same scene), and when the scene itself is
unusable (its nominal twin fails) or ``ATTEMPTS_PER_SCENE`` attempts failed, a new scene seed
(``reroll`` + 1). How often this happened is reported per mode in the summary and the manifest.

Resuming: every finished episode is written at once to ``.work/<split>/<index>.h5`` (atomic
``write_split``; its mp4 is staged under ``.work/videos`` through a temporary name and a rename,
*before* the shard, which is the completion marker). An interrupted run leaves only complete
shards; ``resume=True`` keeps those that match the job and the config and generates the rest.
The split files and the manifest are assembled at the end from the shards; each final file is
written under a temporary name and renamed, the manifest last.

Overwriting: ``overwrite=True`` regenerates from scratch but leaves an existing dataset in place
until the new one is complete: new shards and videos live under ``.work`` until the end; the
final renames then replace the old files (split files first, manifest last), and old videos
that the new manifest does not list are deleted only after that.

Executors: ``executor="process"`` with ``workers=1`` runs in this process; ``workers > 1`` runs
jobs in this process and in ``workers - 1`` local pool processes (``forkserver`` start method,
``spawn`` where unavailable), longest jobs first, each process keeping its compiled scenes and
renderer across episodes (as with any non-fork pool, a script calling this with ``workers > 1``
needs the ``if __name__ == "__main__":`` guard: the workers import the main module).
``executor="ray"`` runs the same jobs
as Ray tasks: a local ``ray.init(num_cpus=workers, include_dashboard=False)`` unless Ray is
already initialised or ``RAY_ADDRESS`` names a cluster (its workers need this package
installed). Jobs return the episode (and mp4 bytes) to the driver, which alone writes files, so
a cluster needs no shared file system. Both give the same episode digests for the same seed.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import dataclasses
import hashlib
import json
import math
import multiprocessing as mp
import os
import queue
import shutil
import tempfile
import threading
import time
import warnings
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sim_tasks import SCENES, PinholeCamera, rollout
from sim_tasks.embodiments import get_embodiment
from watchdog.core.episode import NOMINAL, Episode, forward_fill
from watchdog.core.errors import ConfigError, DatasetError, UnknownNameError, WatchdogError
from watchdog.io.atomic import atomic_path, atomic_write_bytes, atomic_write_json
from watchdog.io.dataset import SPLITS, EpisodeFile, write_split
from watchdog.perception.groundtruth import (
    GroundTruth,
    MaskRecorder,
    read_ground_truth,
    write_ground_truth,
)

from .base import InjectionError, name_code
from .onset import PHYSICAL_FIELDS, first_difference
from .registry import TASKS, benign_modes, check_modes, failure_modes, make_injector
from .runner import PERCEPTIONS, get_scene, make_episode, sample_injection

SPLIT_CODES = {"train": 0, "calib": 1, "test": 2}
EXECUTORS = ("process", "ray")
ATTEMPTS_PER_SCENE = 5  # injector attempts on one scene seed before the scene is redrawn
PAPER_EMBODIMENT = "paper"  # --embodiment paper: the task's default_embodiment
MAX_SCENES = 4  # scene seeds tried per episode before giving up
CALIB_ALPHA = 0.05
MANIFEST_SCHEMA = "robot-watchdog/manifest"
MANIFEST_VERSION = 1
GENERATOR_VERSION = 1  # bump when generation changes what a given seed produces
MIN_MASK_PIXELS = 4  # sim_tasks.rollout's default: smaller masks are invalid observations

__all__ = [
    "GenerationError",
    "Job",
    "episode_seed",
    "generate_dataset",
    "plan_jobs",
    "run_job",
]


class GenerationError(WatchdogError, RuntimeError):
    """No correctly labelled episode could be produced for a job."""


# ----------------------------------------------------------------------------- jobs and seeds
def episode_seed(seed: int, split: str, mode: str, k: int, reroll: int = 0) -> int:
    """Scene seed of the ``k``-th episode of ``mode`` in ``split`` (see module docstring)."""
    entropy = [int(seed), SPLIT_CODES[split], name_code(mode), int(k), int(reroll)]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


@dataclasses.dataclass(frozen=True)
class Job:
    """One episode to generate.

    Attributes:
        split: train, calib or test.
        index: Position in the split file.
        mode: ``nominal``, a benign variation's or a failure mode's name.
        k: Index of this episode among the split's episodes of ``mode`` (seeds use it).
        failure: The failure mode, or None.
        benign: The benign variations.
    """

    split: str
    index: int
    mode: str
    k: int
    failure: str | None = None
    benign: tuple[str, ...] = ()

    @property
    def episode_id(self) -> str:
        return f"{self.split}-{self.index:04d}-{self.mode}"

    def key(self) -> dict[str, Any]:
        return {
            "split": self.split,
            "index": self.index,
            "mode": self.mode,
            "k": self.k,
            "failure": self.failure,
            "benign": list(self.benign),
        }


def plan_jobs(
    n_train: int, n_calib: int, n_test_per_mode: int, failures: Sequence[str], benign: Sequence[str]
) -> list[Job]:
    """Every job of a dataset, split by split; the test split is ordered mode by mode."""
    jobs = [Job("train", i, NOMINAL, i) for i in range(n_train)]
    jobs += [Job("calib", i, NOMINAL, i) for i in range(n_calib)]
    modes: list[tuple[str, str | None, tuple[str, ...]]] = [(NOMINAL, None, ())]
    modes += [(b, None, (b,)) for b in benign]
    modes += [(f, f, ()) for f in failures]
    i = 0
    for mode, failure, ben in modes:
        for k in range(n_test_per_mode):
            jobs.append(Job("test", i, mode, k, failure, ben))
            i += 1
    return jobs


@dataclasses.dataclass(frozen=True)
class GenConfig:
    """What an episode's content depends on (besides its job); resume requires it to match."""

    task: str
    seed: int
    perception: str
    video: bool
    image_size: tuple[int, int] = (256, 256)
    fps: float | None = None
    options: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)
    version: int = GENERATOR_VERSION
    embodiment: str = "gripper"
    cameras: tuple[str, ...] | None = None  # views recorded (None: the scene's one camera)
    track_camera: str | None = None  # the view giving the positions (None: the scene's)

    @property
    def render(self) -> bool:
        return self.video or self.perception == "mask"

    @property
    def multiview(self) -> bool:
        """Recorded with ``--cameras`` / ``--track-camera`` (:func:`_record_views`)."""
        return self.cameras is not None or self.track_camera is not None

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["image_size"] = list(self.image_size)
        if d["embodiment"] == "gripper":  # the key a gripper dataset's config had before arms
            del d["embodiment"]
        for k in ("cameras", "track_camera"):  # keys of multi-view datasets only
            if d[k] is None:
                del d[k]
        return json.loads(json.dumps(d))  # options: tuples -> lists

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.to_json(), sort_keys=True).encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------- one job
def run_job(job: Job, cfg: GenConfig) -> dict[str, Any]:
    """Generate one job's episode, resampling until its labels check out.

    Without rendering each try is one :func:`make_episode` call. With rendering (video or mask
    perception) tries are physics-only probes and only the accepted one is rendered: physics is
    deterministic and unaffected by rendering, which is asserted here.

    The rendered call also records the segmentation-mask ground truth
    (:class:`~watchdog.perception.groundtruth.MaskRecorder`); with mask perception its validity
    and valid centroids are asserted equal to the episode's.

    Returns:
        ``{"episode": Episode, "video": bytes | None, "truth": GroundTruth | None, "attempts",
        "rerolls", "reasons", "seconds"}``; the episode's ``meta["generation"]`` records the
        same.

    Raises:
        GenerationError: no valid episode after ``MAX_SCENES * ATTEMPTS_PER_SCENE`` tries.
    """

    t0 = time.perf_counter()
    reasons: list[str] = []
    attempts = 0
    kw: dict[str, Any] = {
        "episode_id": job.episode_id,
        "options": cfg.options,
        "image_size": tuple(cfg.image_size),
        "fps": cfg.fps,
        "embodiment": cfg.embodiment,
    }
    injected = job.failure is not None or bool(job.benign)
    for reroll in range(MAX_SCENES):
        seed = episode_seed(cfg.seed, job.split, job.mode, job.k, reroll)
        for attempt in range(ATTEMPTS_PER_SCENE if injected else 1):
            attempts += 1
            try:
                ep = make_episode(
                    cfg.task, seed, job.failure, job.benign, perception="projection",
                    attempt=attempt, **kw,
                )  # fmt: skip
            except InjectionError as exc:
                reasons.append(exc.reason)
                if exc.retry == "scene":
                    break
                continue
            video: bytes | None = None
            videos: dict[str, bytes] | None = None
            truth: GroundTruth | None = None
            if cfg.multiview:
                ep, videos, truth = _record_views(job, cfg, seed, attempt, ep)
            elif cfg.render:
                ep, video, truth = _render(job, cfg, seed, attempt, ep, kw)
            generation = {
                "job": job.key(),
                "config": cfg.digest(),
                "attempts": attempts,
                "attempt": attempt,
                "rerolls": reroll,
                "reasons": reasons,
            }
            return {
                "episode": _with_generation(ep, job, generation, video, videos),
                "video": video,
                "videos": videos,
                "truth": truth,
                "attempts": attempts,
                "rerolls": reroll,
                "reasons": reasons,
                "seconds": time.perf_counter() - t0,
            }
    raise GenerationError(
        f"{job.episode_id}: no correctly labelled {job.mode} episode after {attempts} attempts "
        f"(last reasons: {'; '.join(reasons[-3:])})"
    )


def _with_generation(
    ep: Episode,
    job: Job,
    generation: dict[str, Any],
    video: bytes | None,
    videos: Mapping[str, bytes] | None = None,
) -> Episode:
    """``ep`` with ``meta["generation"]`` (how it was made, and its video's sha256) and, with a
    video, ``meta["video"]``: the mp4's path relative to the dataset directory.

    Multi-view (``videos``: view -> mp4 bytes): ``meta["videos"]`` maps each view to its path,
    ``meta["generation"]["videos_sha256"]`` to its sha256, and ``meta["video"]`` /
    ``video_sha256`` are the track camera's (None when it is not recorded)."""
    meta = dict(ep.meta)
    sha = None if video is None else hashlib.sha256(video).hexdigest()
    if videos is not None:
        shas = {v: hashlib.sha256(b).hexdigest() for v, b in videos.items()}
        meta["videos"] = {v: _video_rel(job, v) for v in videos}
        track = str(meta.get("track_camera"))
        meta["video"] = meta["videos"].get(track)
        generation = {**generation, "videos_sha256": shas}
        sha = shas.get(track)
    meta["generation"] = {**generation, "video_sha256": sha}
    if video is not None:
        meta["video"] = _video_rel(job)
    return ep.replace(meta=meta)


def _record_views(
    job: Job, cfg: GenConfig, seed: int, attempt: int, probe: Episode
) -> tuple[Episode, dict[str, bytes] | None, GroundTruth | None]:
    """Record the accepted attempt with ``cfg``'s views and track camera.

    The probe (``make_episode``, projection through the scene's camera) holds the labels and
    the checks; this reruns the same rollout (same injector draw, hooks and seed) with every
    view rendered (``cameras``) and the positions from ``track_camera``, and takes the
    positions, validity, camera and mask ground truth from it. Physics is asserted equal to
    the probe's. (``make_episode`` has no camera arguments yet; with them this would be its
    ``cameras=`` / ``track_camera=`` call, as :func:`_render` is for the single view.)

    Returns:
        The episode, its mp4 bytes per view (None without video) and its mask ground truth
        (None without rendering).
    """
    base = get_scene(cfg.task, cfg.embodiment)
    opts = cfg.options
    inj_f = (
        None
        if job.failure is None
        else make_injector(job.failure, cfg.task, **opts.get(job.failure, {}))
    )
    inj_b = [make_injector(b, cfg.task, **opts.get(b, {})) for b in job.benign]
    draw = sample_injection(base, base.with_variation, seed, attempt, inj_f, inj_b)
    views = cfg.cameras if cfg.video else None
    # the default track camera is the scene's; recorded under an alias (``top``), by that name,
    # so that meta["video"] is its mp4
    track = cfg.track_camera or next(
        (v for v in views or () if base.view_camera(v) == base.camera_name), base.camera_name
    )
    recorder = (
        MaskRecorder(len(base.entity_names), min_pixels=MIN_MASK_PIXELS) if cfg.render else None
    )
    videos: dict[str, bytes] | None = None
    H, W = cfg.image_size
    with tempfile.TemporaryDirectory(prefix="watchdog-gen-") as tmp:
        paths = (
            None
            if views is None
            else {v: os.path.join(tmp, f"{i}.mp4") for i, v in enumerate(views)}
        )
        ep = rollout(
            draw.scene,
            seed,
            render=cfg.render,
            video_path=paths,
            cameras=views,
            track_camera=track,
            plan_hook=draw.plan_hook,
            step_callbacks=draw.step_callbacks,
            on_frame=recorder,
            image_size=(H, W),
            fps=cfg.fps,
            episode_id=job.episode_id,
        )
        if paths is not None:
            videos = {v: Path(p).read_bytes() for v, p in paths.items()}
    if first_difference(ep, probe, PHYSICAL_FIELDS) is not None:
        raise GenerationError(f"{job.episode_id}: recording the views changed the physics")
    pos, valid, source = ep.positions, ep.valid, ep.meta["positions_source"]
    if cfg.render and cfg.perception == "projection":  # masks rendered, positions projected
        cam = PinholeCamera.from_mujoco(
            draw.scene.model, draw.scene.data, draw.scene.view_camera(track), H, W
        )  # a fixed camera (_config refuses a moving one here): its pose at any time
        assert probe.world_positions is not None  # every simulated episode has them
        raw, valid = cam.project(probe.world_positions)
        pos, source = forward_fill(np.where(valid[..., None], raw, np.nan), valid), "projection"
    meta = {k: v for k, v in probe.meta.items() if k not in ("video_path", "videos")}
    meta.update(
        positions_source=source,
        camera=ep.meta["camera"],
        min_mask_pixels=ep.meta["min_mask_pixels"],
        cameras=list(views or ()),
        track_camera=track,
    )
    out = probe.replace(positions=pos, valid=valid, meta=meta)
    truth = None
    if recorder is not None:
        truth = recorder.result()
        _check_truth(job, cfg, out, truth)
    return out, videos, truth


def _check_truth(
    job: Job, cfg: GenConfig, ep: Episode, truth: GroundTruth, same_threshold: bool = True
) -> None:
    """The mask ground truth belongs to ``ep`` (its frames, recorded at the same mask-pixel
    threshold), and with mask perception its centroids are ``ep``'s positions: two reductions
    of the same masks must agree."""
    if not same_threshold or truth.T != ep.T:
        raise GenerationError(f"{job.episode_id}: the mask ground truth does not match the episode")
    if cfg.perception == "mask":
        same = np.array_equal(truth.valid, ep.valid) and np.allclose(
            truth.centroids[truth.valid], ep.positions[ep.valid], atol=1e-6
        )
        if not same:
            raise GenerationError(
                f"{job.episode_id}: the mask ground truth differs from the mask positions"
            )


def _render(
    job: Job, cfg: GenConfig, seed: int, attempt: int, probe: Episode, kw: Mapping[str, Any]
) -> tuple[Episode, bytes | None, GroundTruth]:
    """Render the accepted attempt: the episode, its mp4 bytes and its mask ground truth."""
    n_entities = len(get_scene(cfg.task, cfg.embodiment).entity_names)
    recorder = MaskRecorder(n_entities, min_pixels=MIN_MASK_PIXELS)
    video: bytes | None = None
    with tempfile.TemporaryDirectory(prefix="watchdog-gen-") as tmp:
        path = os.path.join(tmp, "episode.mp4") if cfg.video else None
        # check=False: the probe passed the checks, and the physics is asserted equal to it
        # below (this also skips a benign episode's nominal twin)
        rendered = make_episode(
            cfg.task, seed, job.failure, job.benign, render=True, video_path=path,
            perception=cfg.perception, attempt=attempt, check=False, on_frame=recorder, **kw,
        )  # fmt: skip
        if path is not None:
            video = Path(path).read_bytes()
            # The rollout recorded where it wrote the mp4: a temporary directory, random per
            # run and gone after it. The dataset's video is ``meta["video"]`` (set by run_job).
            meta = {k: v for k, v in rendered.meta.items() if k != "video_path"}
            rendered = rendered.replace(meta=meta)
    if first_difference(rendered, probe, PHYSICAL_FIELDS) is not None:
        raise GenerationError(
            f"{job.episode_id}: rendering changed the physics (non-deterministic)"
        )
    truth = recorder.result()
    _check_truth(job, cfg, rendered, truth, rendered.meta.get("min_mask_pixels") == MIN_MASK_PIXELS)
    return rendered, video, truth


# ----------------------------------------------------------------------------- executors
OnResult = Callable[[Job, dict[str, Any]], None]


def _run_serial(jobs: Sequence[Job], cfg: GenConfig, on_result: OnResult) -> None:
    for job in jobs:
        on_result(job, run_job(job, cfg))


def _longest_first(jobs: Sequence[Job]) -> list[Job]:
    """``jobs`` in the order to hand out: the longest expected first, so that the last jobs to
    finish are short ones and no worker idles for long at the end (longest-processing-time
    scheduling). A failure job rolls out twice (the episode and its nominal twin, which the
    onset needs even when rendering), a benign one twice while checked, a nominal one once;
    the order among equals stays the plan's. Where an episode lands never depends on this."""
    return sorted(jobs, key=lambda j: 0 if j.failure is not None else 1 if j.benign else 2)


# Thread pools inside a worker: the workers already fill the cores, so a library's own
# threads only compete with them. LP_NUM_THREADS is Mesa llvmpipe's rasteriser threads (read
# when a worker creates its GL context, on its first render; the pixels do not depend on it);
# the others apply to libraries a worker loads later (NumPy's is loaded by the preload; its
# BLAS never sees a matrix large enough to thread here).
_WORKER_THREADS = ("LP_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _worker_init() -> None:
    """Pool worker initializer: one thread per library (see :data:`_WORKER_THREADS`)."""
    for name in _WORKER_THREADS:
        os.environ.setdefault(name, "1")


def _mp_context() -> Any:
    methods = mp.get_all_start_methods()
    if "forkserver" in methods:
        ctx = mp.get_context("forkserver")
        # import MuJoCo and the scenes once in the server, not in every forked worker
        ctx.set_forkserver_preload(["failure_injectors"])
        return ctx
    return mp.get_context("spawn")


_FED = object()  # the feeder thread's last message: nothing more comes from the pool
FEEDER_THREAD = "watchdog-generate-feeder"


def _run_pool(jobs: Sequence[Job], cfg: GenConfig, workers: int, on_result: OnResult) -> None:
    """Run ``jobs`` on ``workers - 1`` pool processes and in this process, longest first.

    This process is one of the workers: it starts on the first job at once, while the pool's
    processes are still starting (the forkserver imports MuJoCo, a second or so), and its
    scenes and GL context are already warm. A feeder thread keeps each pool process busy with
    one job at a time from the same queue (so no job waits behind a busy worker while another
    is free) and passes their results here; :func:`run_job` runs in this (the main) thread,
    which owns the GL context, and so does ``on_result``: files are written by one thread.
    """
    todo = collections.deque(_longest_first(jobs))
    lock = threading.Lock()

    def take() -> Job | None:
        with lock:
            return todo.popleft() if todo else None

    results: queue.Queue[Any] = queue.Queue()
    stop = threading.Event()
    with cf.ProcessPoolExecutor(
        max_workers=workers - 1, mp_context=_mp_context(), initializer=_worker_init
    ) as pool:
        feeder = threading.Thread(
            target=_feed_pool, args=(pool, workers - 1, take, cfg, results, stop),
            name=FEEDER_THREAD, daemon=True,
        )  # fmt: skip
        feeder.start()
        try:
            while (job := take()) is not None:
                on_result(job, run_job(job, cfg))
                _drain(results, on_result, block=False)
            _drain(results, on_result, block=True)
        except BaseException:
            stop.set()
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        finally:
            stop.set()
            feeder.join()


def _feed_pool(
    pool: cf.ProcessPoolExecutor,
    slots: int,
    take: Callable[[], Job | None],
    cfg: GenConfig,
    results: queue.Queue[Any],
    stop: threading.Event,
) -> None:
    """The feeder thread of :func:`_run_pool`: up to ``slots`` jobs in flight on ``pool``;
    each finished ``(job, future)`` goes to ``results``, then :data:`_FED`."""
    inflight: dict[cf.Future[dict[str, Any]], Job] = {}
    try:
        while True:
            while len(inflight) < slots and not stop.is_set() and (job := take()) is not None:
                inflight[pool.submit(_pool_job, job, cfg)] = job
            if not inflight:
                return
            done, _ = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)
            for fut in done:
                results.put((inflight.pop(fut), fut))
    except BaseException as exc:  # a broken pool: raised in the main thread
        results.put((None, exc))
    finally:
        results.put(_FED)


def _pool_job(job: Job, cfg: GenConfig) -> dict[str, Any]:
    """:func:`run_job` in a pool process (sent by this module-level name: what runs there is
    the worker's own ``run_job``, whatever this process's name is bound to)."""
    return run_job(job, cfg)


def _drain(results: queue.Queue[Any], on_result: OnResult, *, block: bool) -> None:
    """Hand the pool's finished jobs to ``on_result`` (``block``: until the feeder is done)."""
    while True:
        try:
            item = results.get(block=block)
        except queue.Empty:
            return
        if item is _FED:
            if block:
                return
            results.put(_FED)  # seen early (this process still has jobs): keep it for the end
            return
        job, fut = item
        if job is None:
            raise fut
        on_result(job, fut.result())


def _run_ray(jobs: Sequence[Job], cfg: GenConfig, workers: int, on_result: OnResult) -> None:
    try:
        import ray
    except ImportError:
        raise ConfigError("executor 'ray' needs the ray package (pip install 'ray>=2.9')") from None
    started = False
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        if address:
            try:
                ray.init(address=address, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                raise ConfigError(
                    f"RAY_ADDRESS={address}: cannot connect to a Ray cluster ({first[:160]})"
                ) from None
        else:
            # "local": a private instance, even where `ray start` left a cluster (or a stale
            # /tmp/ray/ray_current_cluster) on this machine, which a bare init would join
            ray.init(
                address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False
            )
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_job)
        cfg_ref = ray.put(cfg)
        todo = collections.deque(_longest_first(jobs))
        pending: dict[Any, Job] = {}
        window = max(2 * workers, 4)  # bounded in-flight results (mp4 bytes can be large)
        while todo or pending:
            while todo and len(pending) < window:
                job = todo.popleft()
                pending[remote.remote(job, cfg_ref)] = job
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                on_result(pending.pop(ref), ray.get(ref))
    finally:
        if started:
            ray.shutdown()


# ----------------------------------------------------------------------------- files
def _shard_path(work: Path, job: Job) -> Path:
    return work / job.split / f"{job.index:06d}.h5"


def _video_rel(job: Job, view: str | None = None) -> str:
    """An episode's mp4 path relative to the dataset: ``<id>.mp4``, or ``<id>.<view>.mp4``
    for one of several recorded views."""
    name = job.episode_id if view is None else f"{job.episode_id}.{view}"
    return f"videos/{job.split}/{name}.mp4"


def _staged_video(work: Path, job: Job, view: str | None = None) -> Path:
    return work / _video_rel(job, view)


def _final_video(out: Path, job: Job, view: str | None = None) -> Path:
    return out / _video_rel(job, view)


def _video_files(cfg: GenConfig, job: Job) -> list[str | None]:
    """The views whose mp4s a job writes (None: the single-view layout's one mp4)."""
    if not cfg.video:
        return []
    if cfg.multiview:
        return list(cfg.cameras or ())
    return [None]


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


Done = tuple[Episode, GroundTruth | None]  # an episode and its mask ground truth


def _load_shard(path: Path, job: Job, cfg: GenConfig, work: Path, out: Path) -> Done | None:
    """The shard's episode if it is complete and belongs to ``job`` under ``cfg``."""
    if not path.is_file():
        return None
    try:
        with EpisodeFile(path) as f:
            if len(f) != 1:
                return None
            ep = f[0]
        (truth,) = read_ground_truth(path)
    except (DatasetError, OSError, ValueError):
        return None  # unreadable: regenerate it
    return _accept((ep, truth), job, cfg, work, out)


def _load_previous(out: Path, cfg: GenConfig) -> dict[str, Done]:
    """Episodes of a complete dataset in ``out`` by id (resume with other counts or modes)."""
    eps: dict[str, Done] = {}
    for split in SPLITS:
        path = out / f"{split}.h5"
        if not path.is_file():
            continue
        try:
            with EpisodeFile(path) as f:
                got = list(f)
            truths = read_ground_truth(path)
        except (DatasetError, OSError):
            continue  # unreadable: its episodes are regenerated
        for ep, truth in zip(got, truths, strict=True):
            eps[ep.episode_id] = (ep, truth)
    return eps


def _has_truth(out: Path, cfg: GenConfig) -> bool:
    """Whether every episode of the dataset in ``out`` has the ground truth ``cfg`` asks for."""
    if not cfg.render:
        return True
    try:
        return all(
            gt is not None for split in SPLITS for gt in read_ground_truth(out / f"{split}.h5")
        )
    except DatasetError:
        return False


def _accept(done: Done, job: Job, cfg: GenConfig, work: Path, out: Path) -> Done | None:
    """``done`` if it was generated for ``job`` under ``cfg`` (and its video and ground truth
    are there)."""
    ep, truth = done
    gen = ep.meta.get("generation") or {}
    if gen.get("job") != job.key() or gen.get("config") != cfg.digest():
        return None
    if cfg.render and (truth is None or truth.T != ep.T):
        return None  # e.g. written before the ground truth was stored: regenerate
    shas = gen.get("videos_sha256") or {}
    for view in _video_files(cfg, job):
        want = gen.get("video_sha256") if view is None else shas.get(view)
        staged, final = _staged_video(work, job, view), _final_video(out, job, view)
        # a crash during assembly may already have moved the video to its final place
        ok = want is not None and any(
            p.is_file() and _sha256_file(p) == want for p in (staged, final)
        )
        if not ok:
            return None
    return done


def _write_split(path: Path, done: Sequence[Done], meta: dict[str, Any]) -> None:
    """:func:`write_split` plus the ground-truth groups, atomically (temp name + rename)."""
    with atomic_path(path) as tmp:
        write_split(tmp, (ep for ep, _ in done), meta=meta)
        if any(truth is not None for _, truth in done):
            write_ground_truth(tmp, [truth for _, truth in done])


def _write_result(work: Path, job: Job, res: Mapping[str, Any]) -> None:
    """Stage the mp4 (temp name + rename), then write the shard: the shard marks completion."""
    video = res.get("video")
    if video is not None:
        atomic_write_bytes(_staged_video(work, job), video)
    for view, data in (res.get("videos") or {}).items():
        atomic_write_bytes(_staged_video(work, job, view), data)
    shard = _shard_path(work, job)
    shard.parent.mkdir(parents=True, exist_ok=True)
    _write_split(shard, [(res["episode"], res.get("truth"))], meta={"shard": job.key()})


# ----------------------------------------------------------------------------- statistics
def _resampling(rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Per-mode and overall resampling statistics from manifest rows."""
    per: dict[str, dict[str, Any]] = {}
    reasons: dict[str, Counter[str]] = {}
    for r in rows:
        m = per.setdefault(
            r["mode"], {"episodes": 0, "resampled": 0, "attempts": 0, "scene_rerolls": 0}
        )
        m["episodes"] += 1
        m["attempts"] += r["attempts"]
        m["resampled"] += int(r["attempts"] > 1)
        m["scene_rerolls"] += r["rerolls"]
        reasons.setdefault(r["mode"], Counter()).update(r["reasons"])
    for mode, m in per.items():
        m["rate"] = m["resampled"] / m["episodes"] if m["episodes"] else 0.0
        m["extra_attempts"] = m["attempts"] - m["episodes"]
        m["reasons"] = dict(reasons[mode])
    n = sum(m["episodes"] for m in per.values())
    resampled = sum(m["resampled"] for m in per.values())
    return {
        "episodes": n,
        "resampled": resampled,
        "rate": resampled / n if n else 0.0,
        "attempts": sum(m["attempts"] for m in per.values()),
        "per_mode": per,
    }


def _row(job: Job, ep: Episode) -> dict[str, Any]:
    gen = ep.meta["generation"]
    row = {
        "split": job.split,
        "index": job.index,
        "episode_id": ep.episode_id,
        "mode": job.mode,
        "failure": ep.failure,
        "benign": list(ep.benign),
        "onset_step": ep.onset_step,
        "affected": list(ep.affected),
        "seed": ep.seed,
        "T": ep.T,
        "sha256": ep.digest(),
        "attempts": gen["attempts"],
        "rerolls": gen["rerolls"],
        "reasons": gen["reasons"],
        "video": ep.meta.get("video"),
        "video_sha256": gen.get("video_sha256"),
    }
    if isinstance(ep.meta.get("videos"), dict):  # multi-view: every view's mp4
        row["videos"] = dict(ep.meta["videos"])
        row["videos_sha256"] = dict(gen.get("videos_sha256") or {})
    return row


# ----------------------------------------------------------------------------- entry point
def _check_counts(n_train: int, n_calib: int, n_test: int) -> list[str]:
    for name, v in (("n_train", n_train), ("n_calib", n_calib), ("n_test_per_mode", n_test)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ConfigError(f"{name} must be an integer, got {v!r}")
        if v < 0:
            raise ConfigError(f"{name} must be >= 0, got {v}")
    if n_train == 0:
        raise ConfigError("n_train must be >= 1: detectors are fitted on the train split")
    notes = []
    need = math.ceil(1.0 / CALIB_ALPHA) - 1  # n >= (1 - alpha)(n + 1) for a finite quantile
    if n_calib < need:
        notes.append(
            f"n_calib={n_calib} is below {need}: a conformal threshold at alpha={CALIB_ALPHA} "
            "will be infinite (no alarms); use more calibration episodes"
        )
    return notes


def _modes(task: str, names: Sequence[str] | None, kind: str) -> list[str]:

    if names is None:
        return list(failure_modes(task) if kind == "failure" else benign_modes(task))
    return check_modes(task, list(names), kind)


def _prepare_out(
    out: Path, cfg: GenConfig, resume: bool, overwrite: bool
) -> tuple[Path, dict[str, Any] | None]:
    """Check the output directory; return the work dir and a complete manifest to reuse."""
    if resume and overwrite:
        raise ConfigError(f"{out}: pass either resume or overwrite, not both")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a directory")
    work = out / ".work"
    existing = out.is_dir() and any(out.iterdir())
    if existing and not (resume or overwrite):
        raise ConfigError(
            f"{out}: output directory exists and is not empty; pass --resume or --overwrite"
        )
    if overwrite and work.exists():
        shutil.rmtree(work)  # unfinished work of an earlier run, never the complete dataset
    reuse: dict[str, Any] | None = None
    if resume and existing:
        cfg_file = work / "config.json"
        manifest_file = out / "manifest.json"
        if cfg_file.is_file():
            old = json.loads(cfg_file.read_text())
            if old != cfg.to_json():
                raise ConfigError(
                    f"{out}: an interrupted run used other settings ({_diff(old, cfg.to_json())}); "
                    "pass --overwrite or the same settings"
                )
        elif manifest_file.is_file():
            man = json.loads(manifest_file.read_text())
            if man.get("config") != cfg.to_json():
                raise ConfigError(
                    f"{out}: the dataset there was generated with other settings "
                    f"({_diff(man.get('config') or {}, cfg.to_json())}); pass --overwrite"
                )
            reuse = man
        else:
            raise ConfigError(
                f"{out}: not a watchdog generate output (no manifest.json or .work); pass --overwrite"
            )
    return work, reuse


def _diff(a: Mapping[str, Any], b: Mapping[str, Any]) -> str:
    keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    return ", ".join(f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in keys) or "none"


def generate_dataset(
    task: str,
    out: str | os.PathLike[str],
    seed: int = 0,
    n_train: int = 100,
    n_calib: int = 30,
    n_test_per_mode: int = 10,
    failures: Sequence[str] | None = None,
    benign: Sequence[str] | None = None,
    video: bool = False,
    perception: str | None = None,
    workers: int = 1,
    executor: str = "process",
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = False,
    *,
    image_size: tuple[int, int] = (256, 256),
    fps: float | None = None,
    injector_options: Mapping[str, Mapping[str, Any]] | None = None,
    embodiment: str = "gripper",
    cameras: Sequence[str] | None = None,
    track_camera: str | None = None,
) -> dict[str, Any]:
    """Generate a train / calib / test dataset of ``task`` under ``out`` (see module docstring).

    Args:
        task: ``table_setting`` or ``conveyor_sorting``.
        out: Dataset directory.
        seed: Dataset seed (>= 0).
        n_train, n_calib: Nominal episodes in train.h5 and calib.h5.
        n_test_per_mode: Test episodes of each mode (nominal, each benign, each failure).
        failures, benign: Mode names (None: all valid for the task).
        video: Render and write an mp4 per episode.
        perception: ``projection`` or ``mask`` (mask centroids; renders); None: mask with
            ``video``, else projection.
        workers: Parallel workers (processes or Ray CPUs).
        executor: ``process`` or ``ray``.
        resume: Keep the completed episodes of an interrupted run in ``out``.
        overwrite: Replace an existing dataset in ``out`` (once the new one is complete).
        progress: Show a tqdm progress bar.
        image_size: (H, W) of the camera.
        fps: Recording rate (None: the scene's).
        injector_options: Per-mode injector options, e.g. ``{"misplacement": {"magnitude":
            (0.05, 0.08)}}``.
        embodiment: The robot (``gripper``, ``so101``, ``panda``, ``aloha``), or ``"paper"``
            for the task's ``default_embodiment`` (the paper's robot: ``so101`` for sorting,
            ``aloha`` for table setting). ``gripper`` stays the default: it generates 3-5x
            faster and keeps existing datasets, the demo and the suite baselines unchanged.
        cameras: Views to record, one mp4 each (``videos/<split>/<id>.<view>.mp4``; implies
            ``video``): ``top`` (= ``main``), ``front`` (table setting), ``left_wrist`` /
            ``right_wrist`` (ALOHA); None: the scene's one camera, in the single-view layout
            (so is ``["main"]`` with the default track camera).
        track_camera: The view whose masks (or projection) give the positions (None: the
            scene's camera, ``main``). A wrist camera needs mask perception when rendering.

    Returns:
        Summary dict: ``task``, ``out``, ``seed``, ``splits`` (episodes per split), ``modes``
        (test episodes per mode), ``failures``, ``benign``, ``perception``, ``video``,
        ``workers``, ``executor``, ``episodes``, ``generated`` (this run), ``reused``
        (from shards or a complete dataset), ``attempts``, ``resampled`` (episodes that needed
        more than one attempt), ``resample_rate``, ``resampling`` (per mode: episodes,
        resampled, rate, attempts, extra_attempts, scene_rerolls, reasons), ``seconds``,
        ``episodes_per_s`` (generated / seconds), ``manifest``, ``warnings``.

    Raises:
        UnknownNameError: unknown task, failure mode or benign variation (or one not valid
            for the task); the message lists the valid names.
        ConfigError: impossible counts, workers < 1, bad executor or perception, an existing
            output directory without ``resume`` / ``overwrite``, or resume with other settings.
    """
    t_start = time.perf_counter()
    cfg, fail_modes, ben_modes, notes = _config(
        task, seed, n_train, n_calib, n_test_per_mode, workers, executor, perception, video,
        failures, benign, injector_options, image_size, fps, embodiment, cameras, track_camera,
    )  # fmt: skip
    for n in notes:
        warnings.warn(n, UserWarning, stacklevel=2)
    out = Path(out)
    work, reuse = _prepare_out(out, cfg, resume, overwrite)
    jobs = plan_jobs(int(n_train), int(n_calib), int(n_test_per_mode), fail_modes, ben_modes)
    base = {
        "task": task,
        "embodiment": cfg.embodiment,
        "out": str(out),
        "seed": int(seed),
        "splits": {s: sum(j.split == s for j in jobs) for s in SPLITS},
        "modes": dict(Counter(j.mode for j in jobs if j.split == "test")),
        "failures": fail_modes,
        "benign": ben_modes,
        "perception": cfg.perception,
        "video": cfg.video,
        "workers": int(workers),
        "executor": executor,
        "episodes": len(jobs),
        "manifest": str(out / "manifest.json"),
        "warnings": notes,
    }
    if cfg.multiview:
        base |= {"cameras": list(cfg.cameras or ()), "track_camera": cfg.track_camera}
    if reuse is not None and _is_complete(out, cfg, reuse, jobs):  # nothing to do
        return base | _run_summary(reuse["resampling"], 0, len(jobs), t_start, 0.0)
    done = _stage(out, work, cfg, jobs, reuse is not None)
    pending = [j for i, j in enumerate(jobs) if i not in done]
    gen_seconds = _execute(jobs, pending, done, cfg, work, executor, int(workers), progress)
    stats = _assemble(out, work, jobs, done, cfg, base)
    shutil.rmtree(work, ignore_errors=True)
    rate = len(pending) / gen_seconds if pending and gen_seconds > 0 else 0.0
    return base | _run_summary(stats, len(pending), len(jobs) - len(pending), t_start, rate)


def _config(
    task: str,
    seed: int,
    n_train: int,
    n_calib: int,
    n_test_per_mode: int,
    workers: int,
    executor: str,
    perception: str | None,
    video: bool,
    failures: Sequence[str] | None,
    benign: Sequence[str] | None,
    injector_options: Mapping[str, Mapping[str, Any]] | None,
    image_size: tuple[int, int],
    fps: float | None,
    embodiment: str = "gripper",
    cameras: Sequence[str] | None = None,
    track_camera: str | None = None,
) -> tuple[GenConfig, list[str], list[str], list[str]]:
    """Check every argument (one clear error each) before anything is written; return the
    config, the failure and benign modes, and the warnings to give (:func:`_check_counts`)."""

    if task not in TASKS:
        raise UnknownNameError(f"unknown task {task!r}; known tasks: {', '.join(TASKS)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    notes = _check_counts(n_train, n_calib, n_test_per_mode)
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ConfigError(f"workers must be an integer >= 1, got {workers!r}")
    if executor not in EXECUTORS:
        raise ConfigError(f"executor {executor!r}: choose one of {', '.join(EXECUTORS)}")
    perception_given = perception
    if perception is None:
        perception = "mask" if video else "projection"
    if perception not in PERCEPTIONS:
        raise ConfigError(f"perception {perception!r}: choose one of {', '.join(PERCEPTIONS)}")
    fail_modes = _modes(task, failures, "failure")
    ben_modes = _modes(task, benign, "benign")
    options = {str(k): dict(v) for k, v in (injector_options or {}).items()}
    if options:
        for name, opts in options.items():
            make_injector(name, task, **opts)  # validate names and options up front
    if embodiment == PAPER_EMBODIMENT:  # the task's own robot (the paper's pairing, Table 7)
        embodiment = SCENES[task].default_embodiment
    get_embodiment(embodiment).check_task(task)  # unknown robot, missing assets: one line
    views, track = _check_views(task, embodiment, cameras, track_camera)
    if cameras is not None and not video:  # --cameras chooses the views to record: videos
        video = True
        perception = "mask" if perception_given is None else perception
    if views is None and track is not None and video:  # --video --track-camera V: V's video
        views = (track,)
    render = bool(video) or perception == "mask"
    if track is not None and render and perception == "projection":
        if get_scene(task, embodiment).view_is_moving(track):
            raise ConfigError(
                f"track camera {track!r} moves with the robot: use perception 'mask' "
                "(a rendered dataset's projection is through a fixed camera)"
            )
    cfg = GenConfig(
        task, int(seed), perception, bool(video), tuple(image_size), fps, options,  # type: ignore[arg-type]
        embodiment=embodiment, cameras=views, track_camera=track,
    )  # fmt: skip
    return cfg, fail_modes, ben_modes, notes


def _check_views(
    task: str, embodiment: str, cameras: Sequence[str] | None, track_camera: str | None
) -> tuple[tuple[str, ...] | None, str | None]:
    """The checked views and track camera, None for the scene's defaults (the single-view
    layout: ``cameras=["main"]`` with the default track camera is that layout).

    Raises:
        SimError: an unknown view (the message lists the scene's views).
        ConfigError: an empty or repeated camera list.
    """
    if cameras is None and track_camera is None:
        return None, None
    scene = get_scene(task, embodiment)
    views = None if cameras is None else tuple(str(c) for c in cameras)
    if views is not None and (not views or len(set(views)) != len(views)):
        raise ConfigError(f"cameras must be distinct view names, got {list(views)}")
    for v in (*(views or ()), *([] if track_camera is None else [track_camera])):
        scene.view_camera(v)
    track = None if track_camera == scene.camera_name else track_camera
    if views == (scene.camera_name,) and track is None:
        views = None
    return views, track


def _is_complete(out: Path, cfg: GenConfig, reuse: Mapping[str, Any], jobs: Sequence[Job]) -> bool:
    """Whether the complete dataset in ``out`` (manifest ``reuse``, same settings) holds exactly
    ``jobs``, with the ground truth ``cfg`` asks for (resume then has nothing to do)."""
    return (
        [(r["split"], r["episode_id"]) for r in reuse["episodes"]]
        == [(j.split, j.episode_id) for j in jobs]
        and _has_truth(out, cfg)
        and _has_videos(out, reuse)
    )


def _has_videos(out: Path, reuse: Mapping[str, Any]) -> bool:
    """Whether every mp4 the manifest lists is there (else those episodes are checked one by
    one, by sha256, and the ones without their videos regenerated)."""
    for r in reuse["episodes"]:
        rels = [r["video"]] if r.get("video") else []
        rels += list((r.get("videos") or {}).values())
        if not all((out / rel).is_file() for rel in rels):
            return False
    return True


def _stage(
    out: Path, work: Path, cfg: GenConfig, jobs: Sequence[Job], reuse: bool
) -> dict[int, Done]:
    """Create the work directory with the config, and collect the episodes already done:
    complete shards of an interrupted run, else (``reuse``) the episodes of a complete dataset
    with the same settings but other counts or modes. Returns position in jobs -> done."""
    out.mkdir(parents=True, exist_ok=True)
    work.mkdir(parents=True, exist_ok=True)
    atomic_write_json(work / "config.json", cfg.to_json())
    previous = _load_previous(out, cfg) if reuse else {}
    done: dict[int, Done] = {}  # position in jobs -> episode and ground truth
    for i, job in enumerate(jobs):
        got = _load_shard(_shard_path(work, job), job, cfg, work, out)
        if got is None and job.episode_id in previous:
            got = _accept(previous[job.episode_id], job, cfg, work, out)
        if got is not None:
            done[i] = got
    return done


def _execute(
    jobs: Sequence[Job],
    pending: Sequence[Job],
    done: dict[int, Done],
    cfg: GenConfig,
    work: Path,
    executor: str,
    workers: int,
    progress: bool,
) -> float:
    """Run the ``pending`` jobs on the executor; each result is staged (video, then shard) and
    added to ``done`` as it arrives. Returns the seconds it took."""
    position = {(j.split, j.index): i for i, j in enumerate(jobs)}

    from tqdm.auto import tqdm

    bar = tqdm(
        total=len(jobs),
        initial=len(done),
        desc=f"generate {cfg.task}",
        unit="ep",
        disable=not progress,
    )
    t_gen = time.perf_counter()

    def on_result(job: Job, res: dict[str, Any]) -> None:
        _write_result(work, job, res)
        done[position[(job.split, job.index)]] = (res["episode"], res.get("truth"))
        bar.update(1)

    try:
        if not pending:
            pass
        elif executor == "ray":
            _run_ray(pending, cfg, workers, on_result)
        elif workers == 1 or len(pending) == 1:
            _run_serial(pending, cfg, on_result)
        else:
            _run_pool(pending, cfg, workers, on_result)
    finally:
        bar.close()
    return time.perf_counter() - t_gen


def _run_summary(
    stats: Mapping[str, Any], generated: int, reused: int, t_start: float, rate: float
) -> dict[str, Any]:
    """The summary's counts of this run and its resampling statistics (:func:`_resampling`)."""
    return {
        "generated": generated,
        "reused": reused,
        "attempts": stats["attempts"],
        "resampled": stats["resampled"],
        "resample_rate": stats["rate"],
        "resampling": stats["per_mode"],
        "seconds": time.perf_counter() - t_start,
        "episodes_per_s": rate,
    }


_GT_NOTE = "per-episode group 'ground_truth' (watchdog.perception.groundtruth)"


def _assemble(
    out: Path,
    work: Path,
    jobs: Sequence[Job],
    done: Mapping[int, Done],
    cfg: GenConfig,
    base: Mapping[str, Any],
) -> dict[str, Any]:
    """Write the split files, move the videos, write the manifest; return its resampling
    statistics (:func:`_resampling`)."""
    final = work / "final"
    final.mkdir(parents=True, exist_ok=True)
    rows = [_row(job, done[i][0]) for i, job in enumerate(jobs)]
    for split in SPLITS:
        _write_split(
            final / f"{split}.h5",
            [done[i] for i, j in enumerate(jobs) if j.split == split],
            meta={
                "task": cfg.task,
                "split": split,
                "generator": "watchdog.generate",  # the producer's stable name (digests), not a module path
                "config": cfg.to_json(),
                "ground_truth": _GT_NOTE if cfg.render else None,
            },
        )
    for job in jobs:
        for view in _video_files(cfg, job):
            src, dst = _staged_video(work, job, view), _final_video(out, job, view)
            if src.is_file():
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
    for split in SPLITS:
        os.replace(final / f"{split}.h5", out / f"{split}.h5")
    stats = _resampling(rows)
    manifest = {
        "schema": MANIFEST_SCHEMA,
        "schema_version": MANIFEST_VERSION,
        "task": cfg.task,
        "seed": cfg.seed,
        "config": cfg.to_json(),
        "splits": {s: {"file": f"{s}.h5", "episodes": base["splits"][s]} for s in SPLITS},
        "modes": base["modes"],
        "failures": base["failures"],
        "benign": base["benign"],
        "resampling": stats,
        "ground_truth": _GT_NOTE if cfg.render else None,
        "episodes": rows,
    }
    atomic_write_json(out / "manifest.json", manifest)
    # only now: old videos that the new dataset does not list (an overwritten dataset's)
    videos = out / "videos"
    if videos.is_dir():
        keep = {str(out / r["video"]) for r in rows if r["video"]}
        keep |= {str(out / p) for r in rows for p in (r.get("videos") or {}).values()}
        for p in videos.rglob("*.mp4"):
            if str(p) not in keep:
                p.unlink()
    return stats
