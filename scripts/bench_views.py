"""Cost of recording several camera views (issue 18 item 4), as ratios measured in one run.

Times one rendered table-setting rollout (mp4 per view written, positions from ``main``'s masks)
with 1, 2 and 3 views on the mocap gripper, and with the paper's four views on ALOHA when its
assets are installed. Prints the median of ``--repeats`` runs per set-up and its ratio to the
single view of the same robot.

    MUJOCO_GL=egl OMP_NUM_THREADS=1 python scripts/bench_views.py --frames 60 --repeats 3
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import sim_tasks
from sim_tasks import rollout
from sim_tasks.errors import SimError

SETUPS = {
    "gripper": (("main",), ("top", "front"), ("top", "front", "wrist")),
    "aloha": (("main",), ("top", "front", "left_wrist", "right_wrist")),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--size", type=int, default=256)
    a = ap.parse_args()
    size = (a.size, a.size)
    for emb, setups in SETUPS.items():
        try:
            scene = sim_tasks.make_scene("table_setting", embodiment=emb)
        except SimError as exc:  # assets not installed
            print(f"{emb}: skipped ({exc})")
            continue
        base = None
        for views in setups:
            times = []
            for r in range(a.repeats + 1):  # the first run warms the renderers up
                with tempfile.TemporaryDirectory() as tmp:
                    paths = {v: Path(tmp) / f"{v}.mp4" for v in views}
                    t0 = time.perf_counter()
                    ep = rollout(
                        scene, 1, render=True, video_path=paths, max_frames=a.frames,
                        image_size=size,
                    )  # fmt: skip
                    if r:
                        times.append(time.perf_counter() - t0)
            med = statistics.median(times)
            base = med if base is None else base
            print(
                f"{emb:8s} {','.join(views):38s} {ep.T:4d} frames  {med:6.2f} s  "
                f"{ep.T / med:6.1f} frames/s  x{med / base:.2f}"
            )


if __name__ == "__main__":
    main()
