"""Tracker tracks versus ground truth, and what they do to failure detection.

Everything comes from the dataset, never from a simulator replay: the video (``meta["video"]``)
and the stored ground truth (:mod:`watchdog.perception.groundtruth`: frame-0 mask boxes, which
initialise the tracker, and per-step mask centroids and validity). Errors are taken only at steps
where the ground-truth mask is valid. For a fair comparison a box tracker is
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

from watchdog.core.episode import NOMINAL, Episode
from watchdog.core.errors import ConfigError, DatasetError
from watchdog.detectors.registry import make_detector
from watchdog.evaluation.pipeline import calibrate, evaluate
from watchdog.io.dataset import load_split, write_split
from watchdog.io.video import read_frames
from watchdog.perception.groundtruth import GROUP, GroundTruth, read_ground_truth
from watchdog.perception.trackers import make_tracker
from watchdog.perception.tracks import Tracks, finalize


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
    gt: Episode | GroundTruth,
    gate_px: float | None = None,
    seconds_per_frame: float = float("nan"),
    *,
    episode_id: str | None = None,
) -> EpisodeComparison:
    """Compare one episode's tracks (a :class:`Tracks` or (positions, valid)) with ``gt``.

    ``gt`` is stored :class:`GroundTruth` (its mask centroids and validity) or an Episode whose
    positions and validity are the ground truth.
    """
    if isinstance(tracks, Tracks):
        pos, val, spf = tracks.positions, tracks.valid, tracks.seconds_per_frame
    else:
        pos, val = (np.asarray(a) for a in tracks)
        spf = seconds_per_frame
    if isinstance(gt, GroundTruth):
        gt_pos, eid = gt.positions, episode_id or ""
    else:
        gt_pos, eid = gt.positions, episode_id or gt.episode_id
    if pos.shape != gt_pos.shape:
        raise ConfigError(f"episode {eid!r}: tracks are {pos.shape}, ground truth {gt_pos.shape}")
    gate = default_gate(gt.image_size) if gate_px is None else float(gate_px)
    _, sw, wrong = identity_switches(pos, val, gt_pos, gt.valid, gate)
    return EpisodeComparison(
        episode_id=eid,
        errors=centroid_errors(pos, gt_pos, gt.valid),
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


def episode_mode(ep: Episode) -> str:
    """The episode's mode: its failure, else its benign variations, else ``nominal``."""
    if ep.failure != NOMINAL:
        return ep.failure
    return "+".join(ep.benign) or NOMINAL


def per_mode(comps: Sequence[EpisodeComparison], modes: Sequence[str]) -> dict[str, Any]:
    """Pooled centroid error and validity agreement per mode (``modes[i]`` of ``comps[i]``)."""
    out: dict[str, Any] = {}
    for mode in dict.fromkeys(modes):
        sel = [c for c, m in zip(comps, modes, strict=True) if m == mode]
        errs = np.concatenate([c.errors.ravel() for c in sel])
        out[mode] = {
            **_stats(errs),
            "validity_agreement": float(
                np.mean(np.concatenate([c.valid_agree.ravel() for c in sel]))
            ),
            "identity_switches": int(sum(int(c.switches.sum()) for c in sel)),
            "episodes": len(sel),
        }
    return out


def tracked_episode(ep: Episode, tracks: Tracks, info: dict[str, Any] | None = None) -> Episode:
    """``ep`` with its positions and validity replaced by the tracker's (meta records the source)."""
    meta = dict(ep.meta)
    meta["positions_source"] = f"tracker:{tracks.backend}"
    meta["perception"] = {"tracker": tracks.backend, **tracks.info, **(info or {})}
    return ep.replace(positions=tracks.positions, valid=tracks.valid, meta=meta)


# ----------------------------------------------------------------------------- stored truth
def load_truth(path: Path, episodes: Sequence[Episode]) -> list[GroundTruth]:
    """The stored ground truth of ``episodes`` (all of split file ``path``, in file order).

    Raises:
        DatasetError: an episode has no ground truth group, or it does not fit the episode.
    """
    truths = read_ground_truth(path)
    if len(truths) != len(episodes):
        raise DatasetError(f"{path}: {len(truths)} ground truths for {len(episodes)} episodes")
    out = []
    for ep, gt in zip(episodes, truths, strict=True):
        if gt is None:
            raise DatasetError(
                f"{path}: episode {ep.episode_id!r} has no stored perception ground truth "
                f"(no {GROUP!r} group); regenerate the dataset with `watchdog generate --video`"
            )
        if (gt.T, gt.C) != (ep.T, ep.C) or gt.image_size != ep.image_size:
            raise DatasetError(
                f"{path}: episode {ep.episode_id!r}: ground truth is T={gt.T}, C={gt.C}, "
                f"{gt.image_size}; the episode T={ep.T}, C={ep.C}, {ep.image_size}"
            )
        out.append(gt)
    return out


def truth_tracks(gt: GroundTruth) -> Tracks:
    """The stored ground truth as :class:`Tracks` (``--tracker oracle``: a self-check whose
    errors must be zero)."""
    return finalize(
        gt.centroids, gt.valid, backend="oracle", seconds_per_frame=0.0, interpolate=False
    )


# ----------------------------------------------------------------------------- datasets
_WORKER_TRACKERS: dict[str, Any] = {}


def _track_job(
    job: tuple[str, np.ndarray, np.ndarray, str, dict[str, Any], int],
) -> tuple[Any, ...]:
    """Worker: decode one video and track it (trackers are built once per process)."""
    video, boxes, present, name, kwargs, T = job
    key = json.dumps([name, kwargs], sort_keys=True, default=str)
    tracker = _WORKER_TRACKERS.get(key)
    if tracker is None:
        tracker = _WORKER_TRACKERS[key] = make_tracker(name, **kwargs)
    frames = read_frames(video)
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


def _video(data_dir: Path, ep: Episode) -> Path:
    rel = ep.meta.get("video") or ep.meta.get("video_path")
    if not rel:
        raise DatasetError(
            f"{data_dir}: episode {ep.episode_id!r} has no meta['video']; generate with --video"
        )
    return Path(rel) if Path(rel).is_absolute() else Path(ep.root or data_dir) / rel


def track_split(
    data_dir: Path,
    episodes: Sequence[Episode],
    truths: Sequence[GroundTruth],
    tracker: str,
    tracker_kwargs: dict[str, Any],
    *,
    workers: int = 1,
    gate_px: float | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[Episode], list[EpisodeComparison]]:
    """Track every episode's video from its stored frame-0 boxes; compare with the stored truth.

    ``tracker="oracle"`` reads the stored ground truth instead of a video (a self-check).

    Returns:
        The tracked episodes (positions and validity replaced) and their comparisons.
    """
    if tracker == "oracle":
        results = [
            (t.positions, t.valid, t.raw, t.seconds_per_frame, t.info)
            for t in map(truth_tracks, truths)
        ]
    else:
        jobs = [
            (str(_video(data_dir, ep)), gt.boxes0, gt.present0, tracker, tracker_kwargs, ep.T)
            for ep, gt in zip(episodes, truths, strict=True)
        ]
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
    for ep, gt, (pos, val, raw, spf, info) in zip(episodes, truths, results, strict=True):
        tr = Tracks(pos, val, raw, None, tracker, spf, info)
        out_eps.append(tracked_episode(ep, tr))
        comps.append(compare_episode(tr, gt, gate_px, episode_id=ep.episode_id))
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

    Reads only the dataset: each episode's video and its stored ground truth (frame-0 boxes,
    mask centroids and validity; :mod:`watchdog.perception.groundtruth`). The simulator is never
    imported, so every failure mode and benign variation (a distractor included) works, and so
    does any dataset converted into the native format with that group added.

    Args:
        data_dir: Dataset directory with ``train.h5``/``calib.h5``/``test.h5`` whose episodes
            carry ``meta["video"]`` (mp4 path relative to ``data_dir``) and a ground-truth group.
        tracker, tracker_kwargs: Backend name and arguments (see :func:`make_tracker`);
            ``oracle`` returns the stored ground truth itself (a self-check: zero error).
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
        ``detection`` details). "Oracle" tracks for detection are the dataset's own positions.

    Raises:
        DatasetError: a split file, a video or an episode's ground truth is missing (the
            message says to regenerate with ``watchdog generate --video``).
    """
    data = Path(data_dir)
    kwargs = dict(tracker_kwargs or {})
    splits = ("train", "calib", "test") if detectors else ("test",)
    oracle: dict[str, list[Episode]] = {}
    tracked: dict[str, list[Episode]] = {}
    comps: list[EpisodeComparison] = []
    modes: list[str] = []
    t0 = time.perf_counter()
    for split in splits:
        f = data / f"{split}.h5"
        if not f.is_file():
            raise DatasetError(f"{data}: no {split}.h5")
        every = load_split(f)
        truth = dict(zip((id(e) for e in every), load_truth(f, every), strict=True))
        eps = select(every, max_episodes)
        oracle[split] = eps
        tracked[split], c = track_split(
            data,
            eps,
            [truth[id(e)] for e in eps],
            tracker,
            kwargs,
            workers=workers,
            gate_px=gate_px,
            progress=progress,
        )
        comps.extend(c)
        modes.extend(episode_mode(e) for e in eps)
        if save_tracks is not None:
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
        "initialiser": "oracle",  # the stored frame-0 mask boxes
        "ground_truth": f"stored ({GROUP!r} group)",
        "data": str(data),
        "task": oracle[splits[0]][0].task,
        "image_size": list(oracle[splits[0]][0].image_size),
        "n_episodes": {s: len(v) for s, v in oracle.items()},
        "gate_px": default_gate(oracle[splits[0]][0].image_size) if gate_px is None else gate_px,
        **summary,
        "per_mode": per_mode(comps, modes),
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
