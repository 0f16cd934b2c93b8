#!/usr/bin/env python
"""Perception benchmark: tracker vs ground truth on a small rendered dataset, and SAM2 CPU speed.

    .venv/bin/python scripts/bench_perception.py generate --out runs/perception/ts --train 20 --calib 20
    .venv/bin/python scripts/bench_perception.py compare --data runs/perception/ts --tracker opencv
    .venv/bin/python scripts/bench_perception.py sam2-speed --image-size 256 --frames 10

``generate`` is a stand-in for ``watchdog generate --video`` (same layout: train/calib/test .h5
with per-episode ``meta["video"]`` relative to the dataset directory, plus ``meta["init_boxes"]``,
the frame-0 oracle boxes). Its failures are injected here through the rollout hooks:

* ``drop``: the gripper releases the object it carries half-way through a carry;
* ``misplace``: one object's target moves by 8 cm.

The onset is the first frame at which any entity's world position departs by more than 1 cm
from the nominal rollout of the same seed (rollouts are deterministic).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _episode(scene: Any, seed: int, out: Path, split: str, failure: str, size: int) -> Any:
    import sim_tasks
    from watchdog.perception import OracleInitialiser

    rng = np.random.default_rng([seed, 7])
    obj = str(rng.choice(scene.objects))
    frac = float(rng.uniform(0.3, 0.7))
    hooks: dict[str, Any] = {}
    if failure == "misplace":
        ang = rng.uniform(0, 2 * np.pi)

        def plan_hook(plan: Any, sc: Any) -> Any:
            return plan.offset_target(obj, (0.08 * np.cos(ang), 0.08 * np.sin(ang)))

        hooks["plan_hook"] = plan_hook
    elif failure == "drop":
        state: dict[str, Any] = {}

        def drop(step: int, ctx: Any) -> None:
            ph = ctx.phase
            if state.get("done") or ph.name != "carry" or ph.holding != obj:
                return
            start = state.setdefault("start", step)
            if step - start >= int(frac * 40):
                ctx.controller.drop()
                ctx.mark("inject_drop", obj=obj)
                state["done"] = True

        hooks["step_callbacks"] = [drop]
    first: dict[str, Any] = {}

    def on_frame(i: int, rgb: np.ndarray, ent: np.ndarray) -> None:
        if i == 0:
            first["rgb"], first["ent"] = rgb.copy(), ent.copy()

    rel = f"videos/{split}/{split}-{seed:04d}.mp4"
    ep = sim_tasks.rollout(
        scene,
        seed,
        render=True,
        image_size=(size, size),
        video_path=out / rel,
        on_frame=on_frame,
        episode_id=f"{split}-{seed:04d}",
        **hooks,
    )
    init = OracleInitialiser(first["ent"], ep.entity_names).initialise(first["rgb"], ep.task)
    meta = dict(ep.meta)
    meta["video"] = rel
    meta["init_boxes"] = [
        b.tolist() if f else None for b, f in zip(init.boxes, init.found, strict=True)
    ]
    if failure == "nominal":
        return ep.replace(meta=meta)
    ref = sim_tasks.rollout(scene, seed)  # nominal twin, no rendering
    T = min(ep.T, ref.T)
    dev = np.linalg.norm(ep.world_positions[:T] - ref.world_positions[:T], axis=-1).max(-1)
    hit = np.flatnonzero(dev > 0.01)
    if hit.size == 0:
        return None  # the injection changed nothing visible (e.g. drop never triggered)
    onset = int(hit[0])
    labels = (np.arange(ep.T) >= onset).astype(np.int8)
    meta["injection"] = {"mode": failure, "object": obj}
    return ep.replace(meta=meta, failure=failure, onset_step=onset, labels=labels)


def generate(
    out: Path, task: str, n_train: int, n_calib: int, n_test: int, size: int, seed: int
) -> dict[str, Any]:
    import sim_tasks
    from watchdog.dataset import atomic_write_json, write_split

    scene = sim_tasks.make_scene(task)
    plan = {
        "train": [("nominal", n_train)],
        "calib": [("nominal", n_calib)],
        "test": [("nominal", n_test), ("drop", n_test), ("misplace", n_test)],
    }
    summary: dict[str, Any] = {"task": task, "image_size": size, "splits": {}}
    s = seed
    t0 = time.perf_counter()
    for split, modes in plan.items():
        eps = []
        for mode, n in modes:
            got = 0
            while got < n:
                ep = _episode(scene, s, out, split, mode, size)
                s += 1
                if ep is not None:
                    eps.append(ep)
                    got += 1
        write_split(out / f"{split}.h5", eps, meta={"generator": "scripts/bench_perception.py"})
        summary["splits"][split] = {m: sum(e.failure == m for e in eps) for m, _ in modes}
        print(
            f"[generate] {split}: {len(eps)} episodes ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    atomic_write_json(out / "manifest.json", summary)
    return summary


def sam2_speed(
    image_size: int, frames: int, objects: int, size: int, threads: int | None = None
) -> dict[str, Any]:
    import torch

    if threads:
        torch.set_num_threads(threads)
    from watchdog.perception.sam2_tracker import SAM2Tracker
    from watchdog.perception.synthetic import moving_shapes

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
    from watchdog.dataset import atomic_write_json

    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate")
    g.add_argument("--out", required=True)
    g.add_argument("--task", default="table_setting")
    g.add_argument("--train", type=int, default=20)
    g.add_argument("--calib", type=int, default=20)
    g.add_argument("--test-per-mode", type=int, default=6)
    g.add_argument("--size", type=int, default=256)
    g.add_argument("--seed", type=int, default=1000)
    c = sub.add_parser("compare")
    c.add_argument("--data", required=True)
    c.add_argument("--tracker", default="opencv")
    c.add_argument("--centroid", default="mask")
    c.add_argument("--method", default="color")
    c.add_argument("--detectors", default="tpc,gnnt")
    c.add_argument("--max-episodes", type=int, default=None)
    c.add_argument("--workers", type=int, default=2)
    c.add_argument("--json", default=None)
    c.add_argument("--save-tracks", default=None)
    s = sub.add_parser("sam2-speed")
    s.add_argument("--image-size", type=int, default=256)
    s.add_argument("--frames", type=int, default=10)
    s.add_argument("--objects", type=int, default=5)
    s.add_argument("--size", type=int, default=256)
    s.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    s.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.cmd == "generate":
        print(
            json.dumps(
                generate(Path(a.out), a.task, a.train, a.calib, a.test_per_mode, a.size, a.seed),
                indent=2,
            )
        )
        return 0
    if a.cmd == "compare":
        from watchdog.perception.compare import compare_dataset
        from watchdog.pipeline import jsonable
        from watchdog.track import format_report

        kw = {"centroid": a.centroid, "method": a.method} if a.tracker == "opencv" else {}
        dets = [d for d in a.detectors.split(",") if d]
        r = compare_dataset(
            a.data,
            a.tracker,
            kw,
            detectors=dets,
            max_episodes=a.max_episodes,
            workers=a.workers,
            save_tracks=a.save_tracks,
        )
        print(format_report(r))
        if a.json:
            atomic_write_json(Path(a.json), jsonable(r))
        return 0
    r = sam2_speed(a.image_size, a.frames, a.objects, a.size, a.threads)
    print(json.dumps(r, indent=2))
    if a.json:
        atomic_write_json(Path(a.json), r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
