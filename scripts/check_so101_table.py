"""Nominal success of the SO-101 on table setting over scene seeds, with the cause per object.

Physics only (no rendering). For each seed: the task check (``meta["success"]``) and, for every
object that failed it, how far it ended from its goal (xy distance, height error, tilt, yaw
error of the fork and knife) and whether it was grasped. The set-up is
:data:`sim_tasks.embodiments.so101.SETUPS` (docs/embodiments.md, "SO-101 on table setting").

Usage::

    MUJOCO_GL=egl OMP_NUM_THREADS=1 python scripts/check_so101_table.py --seeds 0-99 --workers 2
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
from typing import Any

import numpy as np


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    return out


def run_seed(args: tuple[str, str, int]) -> dict[str, Any]:
    """One nominal episode: its success and, per object, where it ended against its goal."""
    from sim_tasks import make_scene, rollout
    from sim_tasks.embodiments.base import yaw_of

    task, embodiment, seed = args
    scene = _scene(task, embodiment, make_scene)
    ep = rollout(scene, seed)
    grasped = [e["obj"] for e in ep.meta["events"] if e["event"] == "grasp"]
    objects = {}
    for obj, ok in ep.meta["success_breakdown"].items():
        pos, quat = scene.body_pose(obj)
        goal = np.asarray(ep.meta["params"]["goal"][obj])
        dyaw = (yaw_of(quat) + np.pi / 2) % np.pi - np.pi / 2
        objects[obj] = {
            "ok": bool(ok),
            "xy_off": round(float(np.hypot(*(pos[:2] - goal[:2]))), 4),
            "dz": round(float(pos[2] - goal[2]), 4),
            "up": round(float(1.0 - 2.0 * (quat[1] ** 2 + quat[2] ** 2)), 3),
            "dyaw": round(float(dyaw), 3),
            "grasps": grasped.count(obj),
        }
    return {"seed": seed, "success": bool(ep.meta["success"]), "objects": objects}


_CACHE: dict[tuple[str, str], Any] = {}


def _scene(task: str, embodiment: str, make_scene: Any) -> Any:
    if (task, embodiment) not in _CACHE:
        _CACHE[(task, embodiment)] = make_scene(task, embodiment=embodiment)
    return _CACHE[(task, embodiment)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="0-19", help="e.g. 0-99 or 0,3,7-9")
    p.add_argument("--task", default="table_setting")
    p.add_argument("--embodiment", default="so101")
    p.add_argument("--workers", type=int, default=1, help="processes (the machine is shared)")
    p.add_argument("--json", help="write the per-seed results here")
    a = p.parse_args(argv)
    jobs = [(a.task, a.embodiment, s) for s in _seeds(a.seeds)]
    if a.workers > 1:
        with mp.get_context("spawn").Pool(a.workers) as pool:
            results = pool.map(run_seed, jobs, chunksize=1)
    else:
        results = [run_seed(j) for j in jobs]
    per_obj: dict[str, int] = {}
    for r in results:
        bad = {o: v for o, v in r["objects"].items() if not v["ok"]}
        for o in bad:
            per_obj[o] = per_obj.get(o, 0) + 1
        print(f"seed {r['seed']:3d} {'ok  ' if r['success'] else 'FAIL'} {json.dumps(bad)}")
    n_ok = sum(r["success"] for r in results)
    print(f"success {n_ok}/{len(results)}; failed objects: {json.dumps(per_obj)}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0 if n_ok == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
