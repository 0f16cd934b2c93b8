#!/usr/bin/env python
"""Perception benchmark: tracker vs ground truth on ``watchdog generate --video`` datasets, and
SAM2 CPU speed.

    .venv/bin/python scripts/bench_perception.py figures --out runs/perception --train 8 --calib 4 --test-per-mode 2
    .venv/bin/python scripts/bench_perception.py compare --data runs/perception/table_setting --tracker opencv
    .venv/bin/python scripts/bench_perception.py sam2-speed --image-size 256 --frames 10

``figures`` generates (or resumes) one ``watchdog generate --video`` dataset per task under
``OUT/<task>`` (:func:`failure_injectors.generate.generate_dataset`: every failure mode and benign
variation, the generator's own injectors and exact onsets) and runs the comparison on each,
writing ``OUT/cmp_<task>_<tracker>_<centroid>.json``. ``compare`` runs it on one such dataset.
The comparison reads only the dataset (videos and the stored ground truth), never the simulator.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TASKS = ("table_setting", "conveyor_sorting")


def compare(
    data: Path, tracker: str, centroid: str, method: str, detectors: list[str], **kw: Any
) -> dict[str, Any]:
    """:func:`watchdog.evaluation.tracking.compare_dataset` on a generated --video dataset."""
    from watchdog.core.errors import DatasetError
    from watchdog.evaluation.tracking import compare_dataset

    man = data / "manifest.json"
    if not man.is_file() or not json.loads(man.read_text()).get("config", {}).get("video"):
        raise DatasetError(f"{data}: not a `watchdog generate --video` dataset (manifest.json)")
    tkw = {"centroid": centroid, "method": method} if tracker == "opencv" else {}
    return compare_dataset(data, tracker, tkw, detectors=detectors, **kw)


def figures(a: argparse.Namespace) -> dict[str, Any]:
    """Generate (resume) one --video dataset per task, then compare the tracker on each."""
    import warnings

    from failure_injectors.generate import generate_dataset
    from watchdog.cli.track import format_report
    from watchdog.evaluation.pipeline import jsonable
    from watchdog.io.atomic import atomic_write_json

    out = Path(a.out)
    reports: dict[str, Any] = {}
    for task in [t for t in a.tasks.split(",") if t]:
        data = out / task
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # small calib: AUPR only
            gen = generate_dataset(
                task, data, seed=a.seed, n_train=a.train, n_calib=a.calib,
                n_test_per_mode=a.test_per_mode, video=True, workers=a.workers,
                resume=data.exists(), progress=True,
            )  # fmt: skip
        print(f"[figures] {task}: {gen['episodes']} episodes ({time.perf_counter() - t0:.0f} s)")
        r = compare(
            data, a.tracker, a.centroid, a.method, [d for d in a.detectors.split(",") if d],
            workers=a.workers,
        )  # fmt: skip
        r["generate"] = {k: gen[k] for k in ("splits", "modes", "seed", "episodes")}
        print(format_report(r), flush=True)
        atomic_write_json(out / f"cmp_{task}_{a.tracker}_{a.centroid}.json", jsonable(r))
        reports[task] = r
    return reports


def sam2_speed(
    image_size: int, frames: int, objects: int, size: int, threads: int | None = None
) -> dict[str, Any]:
    import torch

    if threads:
        torch.set_num_threads(threads)
    from watchdog.perception.synthetic import moving_shapes
    from watchdog.perception.trackers.sam2 import SAM2Tracker

    f, ent, names = moving_shapes(T=frames, size=(size, size), n_objects=objects - 1, seed=0)
    from watchdog.perception import OracleInitialiser

    init = OracleInitialiser(ent[0], names).initialise(f[0], "synthetic")
    t0 = time.perf_counter()
    tr = SAM2Tracker(random_weights=True, image_size=image_size)
    build = time.perf_counter() - t0
    tr.track(f[:2], init.boxes, init.found)  # warm-up
    res = tr.track(f, init.boxes, init.found)
    return {
        "image_size": image_size,
        "frames": frames,
        "objects": objects,
        "video_size": size,
        "seconds_per_frame": res.seconds_per_frame,
        "cpu_seconds_per_frame": res.info["cpu_seconds_per_frame"],
        "load_average_1min": os.getloadavg()[0],
        "build_seconds": build,
        "torch_threads": torch.get_num_threads(),
    }


def main(argv: list[str] | None = None) -> int:
    from watchdog.core.errors import WatchdogError
    from watchdog.io.atomic import atomic_write_json

    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("figures", help="generate --video datasets of each task and compare")
    f.add_argument("--out", default="runs/perception")
    f.add_argument("--tasks", default=",".join(TASKS))
    f.add_argument("--train", type=int, default=8)
    f.add_argument("--calib", type=int, default=4)
    f.add_argument("--test-per-mode", type=int, default=2)
    f.add_argument("--seed", type=int, default=0)
    c = sub.add_parser("compare", help="compare a tracker on one generated --video dataset")
    c.add_argument("--data", required=True)
    c.add_argument("--json", default=None)
    c.add_argument("--max-episodes", type=int, default=None)
    c.add_argument("--save-tracks", default=None)
    for q in (f, c):
        q.add_argument("--tracker", default="opencv")
        q.add_argument("--centroid", default="mask")
        q.add_argument("--method", default="color")
        q.add_argument("--detectors", default="tpc,gnnt")
        q.add_argument("--workers", type=int, default=1)
    s = sub.add_parser("sam2-speed")
    s.add_argument("--image-size", type=int, default=256)
    s.add_argument("--frames", type=int, default=10)
    s.add_argument("--objects", type=int, default=5)
    s.add_argument("--size", type=int, default=256)
    s.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    s.add_argument("--json", default=None)
    a = p.parse_args(argv)
    try:
        if a.cmd == "figures":
            figures(a)
            return 0
        if a.cmd == "compare":
            from watchdog.cli.track import format_report
            from watchdog.evaluation.pipeline import jsonable

            r = compare(
                Path(a.data), a.tracker, a.centroid, a.method,
                [d for d in a.detectors.split(",") if d], max_episodes=a.max_episodes,
                workers=a.workers, save_tracks=a.save_tracks,
            )  # fmt: skip
            print(format_report(r))
            if a.json:
                atomic_write_json(Path(a.json), jsonable(r))
            return 0
    except WatchdogError as exc:
        print(f"bench_perception: error: {exc}", file=sys.stderr)
        return 1
    r = sam2_speed(a.image_size, a.frames, a.objects, a.size, a.threads)
    print(json.dumps(r, indent=2))
    if a.json:
        atomic_write_json(Path(a.json), r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
