"""``watchdog track``: initialise + track entities in a video, or compare a tracker on a dataset.

Two forms::

    watchdog track --video F.mp4 --task T --initialiser NAME --tracker NAME --out FILE.h5
    watchdog track --data DIR --tracker NAME --compare --json FILE [--detectors tpc,gnnt]

The first writes an Episode-compatible track file (a native .h5 split holding one nominal
episode with labels 0), which ``watchdog info`` / ``score`` read. The second runs the tracker on
a generated dataset's videos (``meta["video"]``), initialised from the stored frame-0 mask boxes,
compares it with the stored mask centroids and validity (the dataset's ``ground_truth`` groups,
:mod:`watchdog.perception.groundtruth`; the simulator is never replayed), and
fits/calibrates/scores detectors on oracle tracks and on tracked tracks.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.cli._args import Subparsers
from watchdog.core.errors import ConfigError, DatasetError


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser(
        "track",
        help="track entities in a video, or compare a tracker with ground truth",
        description="Track task entities in a video (paper B.1) or compare a tracker on a dataset.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", help="input video (mp4)")
    src.add_argument("--data", help="generated dataset directory (with --compare)")
    p.add_argument("--task", help="task name (table_setting, conveyor_sorting, a BotFails task)")
    p.add_argument("--initialiser", default="oracle", choices=("oracle", "qwen3vl", "boxes"))
    p.add_argument("--tracker", default="opencv", choices=("oracle", "opencv", "sam2"))
    p.add_argument("--out", help="track file to write (.h5)")
    p.add_argument("--json", help="write a JSON summary / the compare report here")
    p.add_argument("--compare", action="store_true", help="with --data: tracker vs ground truth")
    p.add_argument(
        "--detectors", default="tpc", help="comma-separated detectors for --compare ('' skips)"
    )
    p.add_argument("--max-episodes", type=int, default=None, help="per split, for --compare")
    p.add_argument("--workers", type=int, default=1, help="parallel tracking processes (--compare)")
    p.add_argument("--alpha", type=float, default=0.05)
    p.add_argument(
        "--save-tracks",
        default=None,
        help="with --compare: write the tracked splits to this directory",
    )
    p.add_argument(
        "--segmentation", help=".npz with 'entity_image' (T, H, W) int (oracle backends)"
    )
    p.add_argument(
        "--boxes",
        help="initial boxes: JSON list of [x1,y1,x2,y2] (pixels) or null, per entity, or a .json file",
    )
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--fps", type=float, default=None, help="override the video's frame rate")
    p.add_argument("--device", default="cpu")
    # qwen3vl
    p.add_argument("--qwen-model", help="local Qwen3-VL checkpoint directory (or a cached repo id)")
    p.add_argument("--task-description", default=None)
    p.add_argument("--qwen-max-pixels", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    # sam2
    p.add_argument("--sam2-checkpoint", help="local SAM2 checkpoint (.pt)")
    p.add_argument(
        "--sam2-config",
        default="tiny",
        help="tiny|small|base_plus|large, a sam2 config name or a YAML file",
    )
    p.add_argument("--sam2-image-size", type=int, default=None)
    # opencv
    p.add_argument("--opencv-method", default="color", choices=("color", "mil"))
    p.add_argument("--centroid", default="mask", choices=("mask", "box"))
    p.set_defaults(func=run)


def _tracker_kwargs(a: argparse.Namespace) -> dict[str, Any]:
    if a.tracker == "opencv":
        return {"method": a.opencv_method, "centroid": a.centroid}
    if a.tracker == "sam2":
        if not a.sam2_checkpoint:
            raise ConfigError("--tracker sam2 needs --sam2-checkpoint (see docs/perception.md)")
        kw: dict[str, Any] = {
            "checkpoint": a.sam2_checkpoint,
            "config": a.sam2_config,
            "device": a.device,
        }
        if a.sam2_image_size:
            kw["image_size"] = a.sam2_image_size
        return kw
    return {}


def _load_segmentation(path: str | None, what: str) -> np.ndarray:
    if not path:
        raise ConfigError(
            f"{what} needs --segmentation FILE.npz (key 'entity_image', (T, H, W) int)"
        )
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: segmentation file does not exist")
    try:
        with np.load(p) as z:
            seg = np.asarray(z["entity_image"])
    except (KeyError, ValueError, OSError) as exc:
        raise DatasetError(f"{p}: not an .npz with 'entity_image' ({exc})") from None
    if seg.ndim == 2:
        seg = seg[None]
    if seg.ndim != 3 or not np.issubdtype(seg.dtype, np.integer):
        raise DatasetError(
            f"{p}: 'entity_image' must be (T, H, W) integers, got {seg.shape} {seg.dtype}"
        )
    return seg


def _parse_boxes(text: str, C: int) -> tuple[np.ndarray, np.ndarray]:
    src = Path(text)
    raw = src.read_text() if src.suffix == ".json" and src.is_file() else text
    try:
        rows = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--boxes: not JSON ({exc.msg})") from None
    if not isinstance(rows, list) or len(rows) != C:
        raise ConfigError(f"--boxes: need a list of {C} boxes (or null), got {str(rows)[:60]}")
    try:
        b = np.array([[np.nan] * 4 if r is None else [float(v) for v in r] for r in rows])
    except (TypeError, ValueError):
        raise ConfigError("--boxes: each box must be 4 numbers [x1, y1, x2, y2] or null") from None
    if b.shape != (C, 4):
        raise ConfigError(f"--boxes: each box must be 4 numbers, got shape {b.shape}")
    present = np.array([r is not None for r in rows])
    if not np.isfinite(b[present]).all():
        raise ConfigError("--boxes: a box has a non-finite coordinate")
    return b, present


def run_video(a: argparse.Namespace) -> int:
    from watchdog.core.episode import Episode
    from watchdog.io.dataset import write_split
    from watchdog.io.video import probe, read_frames
    from watchdog.perception.initialisers.base import Initialisation, OracleInitialiser
    from watchdog.perception.initialisers.prompts import task_prompt
    from watchdog.perception.trackers import make_tracker
    from watchdog.perception.trackers.base import OracleTracker
    from watchdog.perception.tracks import check_boxes

    if not a.task:
        raise ConfigError("--video needs --task")
    if not a.out:
        raise ConfigError("--video needs --out FILE.h5")
    out = Path(a.out)
    if out.suffix not in (".h5", ".hdf5"):
        raise ConfigError(f"--out {out}: the track file must be .h5 (a native episode split)")
    prompt = task_prompt(a.task)
    names = prompt.entity_names
    frames = read_frames(a.video, stop=a.max_frames)
    vfps = probe(a.video).fps
    fps = a.fps or vfps or 30.0
    T, H, W = frames.shape[:3]
    seg: np.ndarray | None = None
    if a.initialiser == "oracle" or a.tracker == "oracle":
        seg = _load_segmentation(
            a.segmentation, f"--{'initialiser' if a.initialiser == 'oracle' else 'tracker'} oracle"
        )
        if seg.shape[1:] != (H, W):
            raise DatasetError(
                f"{a.segmentation}: segmentation is {seg.shape[1:]}, video is {(H, W)}"
            )
    # Stage 2's tracker first, so a bad tracker option fails before the (slow) VLM runs
    if a.tracker == "oracle":
        assert seg is not None
        if seg.shape[0] < T:
            raise DatasetError(f"{a.segmentation}: {seg.shape[0]} frames, the video has {T}")
        tracker: Any = OracleTracker(seg[:T])
    else:
        tracker = make_tracker(a.tracker, **_tracker_kwargs(a))
    # Stage 1: initial boxes
    if a.initialiser == "oracle":
        assert seg is not None
        init = OracleInitialiser(seg[0], names).initialise(frames[0], a.task)
    elif a.initialiser == "qwen3vl":
        from watchdog.perception.initialisers.qwen3vl import Qwen3VLInitialiser

        if not a.qwen_model:
            raise ConfigError("--initialiser qwen3vl needs --qwen-model PATH (a local checkpoint)")
        init = Qwen3VLInitialiser(
            a.qwen_model,
            device=a.device,
            seed=a.seed,
            task_description=a.task_description,
            max_image_pixels=a.qwen_max_pixels,
        ).initialise(frames[0], a.task)
    else:
        if not a.boxes:
            raise ConfigError("--initialiser boxes needs --boxes")
        b, present = _parse_boxes(a.boxes, len(names))
        init = Initialisation(names, b, present, names, names, (H, W), "boxes")
    check_boxes(init.boxes, (H, W), init.found, names, what=f"{init.backend} boxes")
    if init.missing:
        print(
            f"watchdog: warning: no initial detection for {', '.join(init.missing)}; "
            "they stay invalid",
            file=sys.stderr,
        )
    tracks = tracker.track(frames, init.boxes, init.found)
    meta = {
        "positions_source": f"tracker:{tracks.backend}",
        "video": str(Path(a.video)),
        "perception": {
            "initialisation": init.to_json(),
            "tracker": tracks.backend,
            **tracks.info,
            "seconds_per_frame": tracks.seconds_per_frame,
        },
    }
    ep = Episode(
        task=a.task,
        entity_names=names,
        entity_classes=np.asarray(prompt.entity_classes),
        positions=tracks.positions,
        valid=tracks.valid,
        labels=np.zeros(T, np.int8),
        image_size=(H, W),
        fps=fps,
        episode_id=Path(a.video).stem,
        meta=meta,
    )
    write_split(out, [ep], meta={"source": "watchdog track", "video": str(a.video)})
    summary = {
        "out": str(out),
        "T": T,
        "image_size": [H, W],
        "fps": fps,
        "initialisation": init.to_json(),
        "tracker": tracks.backend,
        "seconds_per_frame": tracks.seconds_per_frame,
        "valid_fraction": {n: float(tracks.valid[:, i].mean()) for i, n in enumerate(names)},
    }
    if a.json:
        from watchdog.io.atomic import atomic_write_json

        atomic_write_json(Path(a.json), summary)
    print(
        f"tracked {len(names)} entities over {T} frames with {a.initialiser} + {tracks.backend} "
        f"({tracks.seconds_per_frame * 1000:.1f} ms/frame) -> {out}"
    )
    return 0


def run_compare(a: argparse.Namespace) -> int:
    from watchdog.evaluation.pipeline import jsonable
    from watchdog.evaluation.tracking import compare_dataset
    from watchdog.io.atomic import atomic_write_json

    if not a.compare:
        raise ConfigError("--data needs --compare (tracker vs ground truth)")
    if a.initialiser != "oracle":
        raise ConfigError(
            "--compare initialises from the dataset's stored frame-0 mask boxes "
            "(--initialiser oracle)"
        )
    if a.max_episodes is not None and a.max_episodes < 1:
        raise ConfigError(f"--max-episodes must be >= 1, got {a.max_episodes}")
    if not Path(a.data).is_dir():
        raise DatasetError(f"{a.data}: not a dataset directory")
    dets = [d.strip() for d in a.detectors.split(",") if d.strip()]
    report = compare_dataset(
        a.data,
        a.tracker,
        _tracker_kwargs(a),
        detectors=dets,
        max_episodes=a.max_episodes,
        alpha=a.alpha,
        workers=max(1, a.workers),
        save_tracks=a.save_tracks,
    )
    if a.json:
        atomic_write_json(Path(a.json), jsonable(report))
    print(format_report(report))
    return 0


def format_report(r: dict[str, Any]) -> str:
    """Plain-text table of a compare report."""

    def f(v: Any) -> str:
        return "-" if v is None else f"{v:.2f}"

    lines = [
        f"tracker {r['tracker']} on {r['data']} ({r['task']}, {sum(r['n_episodes'].values())} episodes, "
        f"{r['n_steps']} steps, {r['seconds_per_frame'] * 1000:.1f} ms/frame)",
        f"{'entity':<12} {'median px':>9} {'p90 px':>8} {'valid agree':>11} {'id switches':>11}",
    ]
    for n, e in r["per_entity"].items():
        lines.append(
            f"{n:<12} {f(e['median_px']):>9} {f(e['p90_px']):>8} {e['validity_agreement']:>11.3f} {e['identity_switches']:>11d}"
        )
    lines.append(
        f"{'overall':<12} {f(r['median_px']):>9} {f(r['p90_px']):>8} {r['validity_agreement']:>11.3f} {r['identity_switches']:>11d}"
    )
    for d in r.get("aupr_oracle", {}):
        lines.append(
            f"{d}: AUPR oracle {r['aupr_oracle'][d]:.3f} tracked {r['aupr_tracked'][d]:.3f} "
            f"(delta {r['aupr_delta'][d]:+.3f}); max-MCC oracle {r['mcc_oracle'][d]:.3f} tracked {r['mcc_tracked'][d]:.3f}"
        )
    return "\n".join(lines)


def run(a: argparse.Namespace) -> int:
    """``--video``: write a track file; ``--data``: the compare report."""
    return run_video(a) if a.video else run_compare(a)
