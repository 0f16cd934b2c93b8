"""Tracker tracks versus ground truth, and what they do to failure detection.

Ground truth is the simulator's mask centroids (the dataset's positions and validity). Errors are
taken only at steps where the ground-truth mask is valid. For a fair comparison a box tracker is
best run with ``centroid="mask"`` (the centroid of its segmented support, the quantity the ground
truth measures); ``centroid="box"`` reports the plain box centre.

Identity switches follow CLEAR-MOT: at each step, last step's correspondences that are still
within ``gate_px`` are kept, the other valid tracks and ground-truth entities are matched by the
Hungarian method on centroid distance (gated at ``gate_px``), and a switch is counted whenever an
entity's matched track differs from the one it was last matched to.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from ..episode import Episode
from ..errors import ConfigError, DatasetError
from .initialiser import OracleInitialiser
from .tracker import make_tracker
from .tracks import Tracks


def default_gate(image_size: tuple[int, int]) -> float:
    """Matching gate for identity switches: 8 % of the larger image side (20 px at 256²)."""
    return 0.08 * float(max(image_size))


def centroid_errors(
    positions: np.ndarray, gt_positions: np.ndarray, gt_valid: np.ndarray
) -> np.ndarray:
    """(T, C) Euclidean error in pixels, NaN where the ground truth is invalid."""
    err = np.linalg.norm(np.asarray(positions) - np.asarray(gt_positions), axis=-1)
    return np.where(np.asarray(gt_valid, bool), err, np.nan)


def identity_switches(
    positions: np.ndarray,
    valid: np.ndarray,
    gt_positions: np.ndarray,
    gt_valid: np.ndarray,
    gate_px: float,
) -> tuple[int, np.ndarray, np.ndarray]:
    """CLEAR-MOT identity switches (Bernardin & Stiefelhagen 2008).

    Track c starts out matched to entity c (it was initialised on it). At each step, a
    correspondence (entity, track) of the previous match that is still within ``gate_px`` is
    kept; the remaining valid entities and tracks are matched by the Hungarian method on
    centroid distance, gated at ``gate_px``. A switch is counted when an entity is
    matched to a track other than the one it was last matched to.

    Args:
        positions, valid: (T, C, 2) / (T, C) tracks (track c is meant for entity c).
        gt_positions, gt_valid: (T, C, 2) / (T, C) ground truth.
        gate_px: Largest matching distance.

    Returns:
        total switches, per-entity switches (C,), and (C,) the number of steps at which each
        entity was matched to another entity's track.
    """
    from scipy.optimize import linear_sum_assignment

    T, C = gt_valid.shape
    last = np.arange(C)  # track c was initialised on entity c
    sw = np.zeros(C, np.int64)
    wrong = np.zeros(C, np.int64)
    for t in range(T):
        match: dict[int, int] = {}
        for ent in range(C):  # keep last correspondences that are still valid
            trk = int(last[ent])
            if gt_valid[t, ent] and valid[t, trk]:
                if np.linalg.norm(gt_positions[t, ent] - positions[t, trk]) <= gate_px:
                    match[ent] = trk
        used = set(match.values())
        g = np.array([e for e in np.flatnonzero(gt_valid[t]).tolist() if e not in match], int)
        k = np.array([c for c in np.flatnonzero(valid[t]).tolist() if c not in used], int)
        if g.size and k.size:
            d = np.linalg.norm(gt_positions[t, g][:, None] - positions[t, k][None], axis=-1)
            cost = np.where(d <= gate_px, d, 1e6)
            rows, cols = linear_sum_assignment(cost)
            for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
                if cost[r, c] < 1e6:
                    match[int(g[r])] = int(k[c])
        for ent, trk in match.items():
            if last[ent] != trk:
                sw[ent] += 1
            last[ent] = trk
            wrong[ent] += int(trk != ent)
    return int(sw.sum()), sw, wrong


@dataclasses.dataclass
class EpisodeComparison:
    """Per-episode comparison arrays (kept to pool statistics over episodes)."""

    episode_id: str
    errors: np.ndarray  # (T, C) px, NaN where gt invalid
    valid_agree: np.ndarray  # (T, C) bool
    switches: np.ndarray  # (C,)
    wrong_identity: np.ndarray  # (C,)
    seconds_per_frame: float


def compare_episode(
    tracks: Tracks | tuple[np.ndarray, np.ndarray],
    gt: Episode,
    gate_px: float | None = None,
    seconds_per_frame: float = float("nan"),
) -> EpisodeComparison:
    """Compare one episode's tracks (a :class:`Tracks` or (positions, valid)) with ``gt``."""
    if isinstance(tracks, Tracks):
        pos, val, spf = tracks.positions, tracks.valid, tracks.seconds_per_frame
    else:
        pos, val = (np.asarray(a) for a in tracks)
        spf = seconds_per_frame
    if pos.shape != gt.positions.shape:
        raise ConfigError(
            f"episode {gt.episode_id!r}: tracks are {pos.shape}, ground truth {gt.positions.shape}"
        )
    gate = default_gate(gt.image_size) if gate_px is None else float(gate_px)
    _, sw, wrong = identity_switches(pos, val, gt.positions, gt.valid, gate)
    return EpisodeComparison(
        episode_id=gt.episode_id,
        errors=centroid_errors(pos, gt.positions, gt.valid),
        valid_agree=np.asarray(val, bool) == gt.valid,
        switches=sw,
        wrong_identity=wrong,
        seconds_per_frame=float(spf),
    )


def _stats(e: np.ndarray) -> dict[str, float | None]:
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"median_px": None, "p90_px": None, "mean_px": None, "max_px": None}
    return {
        "median_px": float(np.median(e)),
        "p90_px": float(np.percentile(e, 90)),
        "mean_px": float(e.mean()),
        "max_px": float(e.max()),
    }


def summarise(comps: Sequence[EpisodeComparison], entity_names: Sequence[str]) -> dict[str, Any]:
    """Pooled centroid error, validity agreement and identity switches, overall and per entity."""
    if not comps:
        raise ConfigError("compare: no episodes to summarise")
    errs = np.concatenate([c.errors for c in comps])  # (sum T, C)
    agree = np.concatenate([c.valid_agree for c in comps])
    sw = np.sum([c.switches for c in comps], axis=0)
    wrong = np.sum([c.wrong_identity for c in comps], axis=0)
    per = {
        n: {
            **_stats(errs[:, i]),
            "validity_agreement": float(agree[:, i].mean()),
            "identity_switches": int(sw[i]),
            "wrong_identity_steps": int(wrong[i]),
        }
        for i, n in enumerate(entity_names)
    }
    spf = [c.seconds_per_frame for c in comps if np.isfinite(c.seconds_per_frame)]
    return {
        **_stats(errs.ravel()),
        "validity_agreement": float(agree.mean()),
        "identity_switches": int(sw.sum()),
        "wrong_identity_steps": int(wrong.sum()),
        "episodes_with_switch": int(sum(int(c.switches.sum() > 0) for c in comps)),
        "n_tracked": len(comps),
        "n_steps": int(errs.shape[0]),
        "seconds_per_frame": float(np.mean(spf)) if spf else None,
        "per_entity": per,
    }


def tracked_episode(ep: Episode, tracks: Tracks, info: dict[str, Any] | None = None) -> Episode:
    """``ep`` with its positions and validity replaced by the tracker's (meta records the source)."""
    meta = dict(ep.meta)
    meta["positions_source"] = f"tracker:{tracks.backend}"
    meta["perception"] = {"tracker": tracks.backend, **tracks.info, **(info or {})}
    return ep.replace(positions=tracks.positions, valid=tracks.valid, meta=meta)


# ----------------------------------------------------------------------------- initial boxes
def _variation(js: Any) -> Any:
    if not js:
        return None
    from sim_tasks.mjcf import Distractor, SceneVariation

    if js.get("edit"):
        raise DatasetError(f"scene variation with a model edit {js['edit']!r} cannot be replayed")
    return SceneVariation(
        distractors=tuple(Distractor(**_tuples(d)) for d in js.get("distractors", [])),
        camera_shift=tuple(js.get("camera_shift", (0.0, 0.0, 0.0))),
        light_scale=float(js.get("light_scale", 1.0)),
        light_shift=tuple(js.get("light_shift", (0.0, 0.0, 0.0))),
    )


def _tuples(d: dict[str, Any]) -> dict[str, Any]:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


class _Stop(Exception):
    pass


def sim_first_frame(ep: Episode) -> tuple[np.ndarray, np.ndarray]:
    """Replay a simulated episode's frame 0: RGB (H, W, 3) and entity image (H, W).

    Frame 0 is recorded before the controller's first step, so failure injections (plan hooks,
    step callbacks) do not change it; benign variations are rebuilt from ``meta["variation"]``.
    """
    try:
        import sim_tasks
    except ImportError as exc:
        raise DatasetError(
            f"episode {ep.episode_id!r}: initial boxes need meta['init_boxes'] or sim_tasks ({exc})"
        ) from None
    if ep.seed is None:
        raise DatasetError(f"episode {ep.episode_id!r}: no seed, cannot replay frame 0")
    got: dict[str, np.ndarray] = {}

    def on_frame(i: int, rgb: np.ndarray, ent: np.ndarray) -> None:
        got["rgb"], got["ent"] = rgb.copy(), ent.copy()
        raise _Stop

    scene = sim_tasks.make_scene(ep.task)
    try:
        sim_tasks.rollout(
            scene,
            ep.seed,
            render=True,
            image_size=ep.image_size,
            fps=ep.fps,
            variation=_variation(ep.meta.get("variation")),
            on_frame=on_frame,
        )
    except _Stop:
        pass
    if "ent" not in got:
        raise DatasetError(f"episode {ep.episode_id!r}: replay recorded no frame")
    return got["rgb"], got["ent"]


def oracle_boxes(ep: Episode, frame0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frame-0 oracle boxes (C, 4) and present (C,) of a simulated episode.

    Uses ``meta["init_boxes"]`` (a list of [x1, y1, x2, y2] or null per entity) when the dataset
    stored them, else replays frame 0 of the simulation.
    """
    stored = ep.meta.get("init_boxes")
    if stored is not None:
        if len(stored) != ep.C:
            raise DatasetError(
                f"episode {ep.episode_id!r}: meta['init_boxes'] has {len(stored)} rows, {ep.C} entities"
            )
        b = np.array([[np.nan] * 4 if r is None else r for r in stored], dtype=np.float64)
        return b, np.asarray(np.isfinite(b).all(1))
    rgb, ent = sim_first_frame(ep)
    init = OracleInitialiser(
        ent, ep.entity_names, min_pixels=int(ep.meta.get("min_mask_pixels") or 4)
    )
    res = init.initialise(rgb if frame0 is None else frame0, ep.task)
    return res.boxes, res.found


# ----------------------------------------------------------------------------- datasets
_WORKER_TRACKERS: dict[str, Any] = {}


def _track_job(
    job: tuple[str, np.ndarray, np.ndarray, str, dict[str, Any], int],
) -> tuple[Any, ...]:
    """Worker: decode one video and track it (trackers are built once per process)."""
    from .frames import read_frames

    video, boxes, present, name, kwargs, T = job
    key = json.dumps([name, kwargs], sort_keys=True, default=str)
    tracker = _WORKER_TRACKERS.get(key)
    if tracker is None:
        tracker = _WORKER_TRACKERS[key] = make_tracker(name, **kwargs)
    frames, _ = read_frames(video)
    if frames.shape[0] != T:
        raise DatasetError(f"{video}: {frames.shape[0]} frames, the episode has {T} steps")
    tr = tracker.track(frames, boxes, present)
    return tr.positions, tr.valid, tr.raw, tr.seconds_per_frame, tr.info


def select(episodes: Sequence[Episode], n: int | None) -> list[Episode]:
    """At most ``n`` episodes, taken round-robin over failure modes (nominal included)."""
    if n is None or n >= len(episodes):
        return list(episodes)
    groups: dict[str, list[Episode]] = {}
    for ep in episodes:
        groups.setdefault(ep.failure, []).append(ep)
    out: list[Episode] = []
    queues = list(groups.values())
    i = 0
    while len(out) < n:
        q = queues[i % len(queues)]
        k = i // len(queues)
        if k < len(q):
            out.append(q[k])
        i += 1
        if i > n * len(queues) + len(episodes):
            break
    return out


def track_split(
    data_dir: Path,
    episodes: Sequence[Episode],
    tracker: str,
    tracker_kwargs: dict[str, Any],
    *,
    workers: int = 1,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[Episode], list[EpisodeComparison]]:
    """Track every episode's video; return tracked episodes and their comparisons."""
    jobs = []
    for ep in episodes:
        rel = ep.meta.get("video") or ep.meta.get("video_path")
        if not rel:
            raise DatasetError(
                f"{data_dir}: episode {ep.episode_id!r} has no meta['video']; generate with --video"
            )
        video = Path(rel) if Path(rel).is_absolute() else Path(ep.root or data_dir) / rel
        boxes, present = oracle_boxes(ep)
        jobs.append((str(video), boxes, present, tracker, tracker_kwargs, ep.T))
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            results = list(ex.map(_track_job, jobs))
    else:
        results = []
        for ep, job in zip(episodes, jobs, strict=True):
            results.append(_track_job(job))
            if progress:
                progress(ep.episode_id)
    out_eps, comps = [], []
    for ep, (pos, val, raw, spf, info) in zip(episodes, results, strict=True):
        tr = Tracks(pos, val, raw, None, tracker, spf, info)
        out_eps.append(tracked_episode(ep, tr))
        comps.append(compare_episode(tr, ep))
    return out_eps, comps


def detection_quality(
    oracle: dict[str, list[Episode]],
    tracked: dict[str, list[Episode]],
    detectors: Sequence[str],
    *,
    alpha: float = 0.05,
    presets: dict[str, str | None] | None = None,
) -> dict[str, Any]:
    """Fit each detector on train, calibrate on calib, score test: oracle tracks vs tracked.

    Returns ``{det: {"oracle": {"aupr", "max_mcc", "mcc", ...}, "tracked": {...}}}``.
    """
    from ..pipeline import calibrate, evaluate
    from ..registry import make_detector

    presets = presets or {}
    out: dict[str, Any] = {}
    for name in detectors:
        out[name] = {}
        for which, splits in (("oracle", oracle), ("tracked", tracked)):
            t0 = time.perf_counter()
            det = make_detector(name, preset=presets.get(name))
            det.fit(splits["train"])
            cal = calibrate(det, splits["calib"], alpha)
            rec, _ = evaluate(det, cal, splits["test"])
            step = rec["step"]
            out[name][which] = {
                "aupr": float(step["aupr"]),
                "max_mcc": float(step["max_mcc"]),
                "mcc": float(step.get("mcc", float("nan"))),
                "tpr": float(step.get("tpr", float("nan"))),
                "tnr": float(step.get("tnr", float("nan"))),
                "seconds": time.perf_counter() - t0,
            }
    return out


DEFAULT_PRESETS = {"gnnt": "cpu"}


def compare_dataset(
    data_dir: str | os.PathLike[str],
    tracker: str,
    tracker_kwargs: dict[str, Any] | None = None,
    *,
    detectors: Sequence[str] = ("tpc",),
    max_episodes: int | None = None,
    alpha: float = 0.05,
    workers: int = 1,
    gate_px: float | None = None,
    save_tracks: str | os.PathLike[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run ``tracker`` on a generated dataset's videos and report against the ground truth.

    Args:
        data_dir: Dataset directory with ``train.h5``/``calib.h5``/``test.h5`` whose episodes
            carry ``meta["video"]`` (mp4 path relative to ``data_dir``).
        tracker, tracker_kwargs: Backend name and arguments (see :func:`make_tracker`).
        detectors: Detectors to fit on oracle and on tracked tracks (empty: skip detection).
        max_episodes: At most this many episodes per split (test: round-robin over modes).
        alpha: Conformal level for calibration.
        workers: Processes tracking videos in parallel.
        gate_px: Identity-switch matching gate (default 8 % of the image side).
        save_tracks: Also write the tracked splits here (a dataset directory of the same layout,
            so ``watchdog fit/calibrate/evaluate`` run on tracker tracks).

    Returns:
        The report dict (``tracker``, ``median_px``, ``p90_px``, ``identity_switches``,
        ``validity_agreement``, ``per_entity``, ``aupr_oracle``/``aupr_tracked`` per detector,
        ``detection`` details).
    """
    from ..dataset import load_split

    data = Path(data_dir)
    kwargs = dict(tracker_kwargs or {})
    if tracker == "oracle":
        raise ConfigError(
            "compare: the oracle tracks are the dataset's own positions; pick opencv or sam2"
        )
    splits = ("train", "calib", "test") if detectors else ("test",)
    oracle: dict[str, list[Episode]] = {}
    tracked: dict[str, list[Episode]] = {}
    comps: list[EpisodeComparison] = []
    t0 = time.perf_counter()
    for split in splits:
        f = data / f"{split}.h5"
        if not f.is_file():
            raise DatasetError(f"{data}: no {split}.h5")
        eps = select(load_split(f), max_episodes)
        oracle[split] = eps
        tracked[split], c = track_split(
            data, eps, tracker, kwargs, workers=workers, progress=progress
        )
        if gate_px is not None:
            c = [
                compare_episode((t.positions, t.valid), e, gate_px, x.seconds_per_frame)
                for t, e, x in zip(tracked[split], eps, c, strict=True)
            ]
        comps.extend(c)
        if save_tracks is not None:
            from ..dataset import write_split

            write_split(
                Path(save_tracks) / f"{split}.h5",
                tracked[split],
                meta={"source": f"watchdog track --compare ({tracker})", "data": str(data)},
            )
    names = oracle[splits[0]][0].entity_names
    summary = summarise(comps, names)
    report: dict[str, Any] = {
        "tracker": tracker,
        "tracker_kwargs": kwargs,
        "initialiser": "oracle",
        "data": str(data),
        "task": oracle[splits[0]][0].task,
        "image_size": list(oracle[splits[0]][0].image_size),
        "n_episodes": {s: len(v) for s, v in oracle.items()},
        "gate_px": default_gate(oracle[splits[0]][0].image_size) if gate_px is None else gate_px,
        **summary,
        "tracking_seconds": time.perf_counter() - t0,
    }
    if detectors:
        det = detection_quality(
            oracle,
            tracked,
            detectors,
            alpha=alpha,
            presets={k: v for k, v in DEFAULT_PRESETS.items()},
        )
        report["detection"] = det
        report["aupr_oracle"] = {k: v["oracle"]["aupr"] for k, v in det.items()}
        report["aupr_tracked"] = {k: v["tracked"]["aupr"] for k, v in det.items()}
        report["aupr_delta"] = {
            k: v["tracked"]["aupr"] - v["oracle"]["aupr"] for k, v in det.items()
        }
        report["mcc_oracle"] = {k: v["oracle"]["max_mcc"] for k, v in det.items()}
        report["mcc_tracked"] = {k: v["tracked"]["max_mcc"] for k, v in det.items()}
    return report
