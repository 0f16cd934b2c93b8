"""Benchmark the simulation testbed (a script, not a test: timings never go into tests).

For each scene it prints:

* episodes/s of physics-only rollouts (``render=False``),
* episodes/s with 256² RGB + segmentation, without and with mp4 writing,
* the raw limit of the same episodes: ``mj_step`` alone for the same number of physics steps
  plus rendering alone (scene update + RGB pass + segmentation pass + pixel read-back, no
  decoding) for the same number of frames, and generation speed as a ratio of it,
* the task-success rate over ``--seeds`` nominal seeds (default 100).

``--docs`` also saves the first and last frames of seed 0 as ``docs/sim_<scene>_{first,last}.png``.

Run: ``MUJOCO_GL=egl .venv/bin/python scripts/bench_sim.py``
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sim_tasks  # noqa: E402  (sets MUJOCO_GL before mujoco is imported)
from sim_tasks._gl import mujoco  # noqa: E402
from sim_tasks.rollout import _renderer  # noqa: E402


def raw_limit(
    scene: sim_tasks.Scene, n_control: int, n_frames: int, size: int
) -> tuple[float, float]:
    """Seconds for ``n_control`` control steps of bare physics and ``n_frames`` bare renders."""
    scene.reset(sim_tasks.scene_rng(0))
    m, d = scene.model, scene.data
    t0 = time.perf_counter()
    for _ in range(n_control):
        mujoco.mj_step(m, d, nstep=scene.control_substeps)
    phys = time.perf_counter() - t0
    r = _renderer(scene, size, size, False)
    scene.reset(sim_tasks.scene_rng(0))
    flags = r._scene.flags
    t0 = time.perf_counter()
    for _ in range(n_frames):
        r.update(d)
        mujoco.mjr_render(r._rect, r._scene, r._ctx)
        mujoco.mjr_readPixels(r._rgb, None, r._rect, r._ctx)
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        mujoco.mjr_render(r._rect, r._scene, r._ctx)
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = False
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        mujoco.mjr_readPixels(r._seg, None, r._rect, r._ctx)
    rend = time.perf_counter() - t0
    return phys, rend


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="*", default=list(sim_tasks.SCENES))
    ap.add_argument("--seeds", type=int, default=100, help="seeds for the success rate")
    ap.add_argument("--physics-episodes", type=int, default=10)
    ap.add_argument("--render-episodes", type=int, default=3)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--docs", action="store_true", help="save docs/sim_<scene>_{first,last}.png")
    args = ap.parse_args()
    size = args.size
    print(
        f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}  mujoco {mujoco.__version__}  image {size}x{size}"
    )
    for name in args.scenes:
        scene = sim_tasks.make_scene(name)
        sim_tasks.rollout(scene, 0, render=True, image_size=(size, size))  # warm-up: GL context

        t0 = time.perf_counter()
        eps = [sim_tasks.rollout(scene, s) for s in range(args.physics_episodes)]
        phys_s = (time.perf_counter() - t0) / len(eps)

        # Per seed, interleaved so that the three runs share the machine's load at that moment:
        # generation with rendering, generation with rendering + mp4, and the raw limit.
        gen, vid, raw, Ts, raw_parts = [], [], [], [], []
        with tempfile.TemporaryDirectory() as tmp:
            for s in range(100, 100 + args.render_episodes):
                t0 = time.perf_counter()
                ep = sim_tasks.rollout(scene, s, render=True, image_size=(size, size))
                gen.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                sim_tasks.rollout(
                    scene, s, render=True, image_size=(size, size), video_path=f"{tmp}/{s}.mp4"
                )
                vid.append(time.perf_counter() - t0)
                p, r = raw_limit(scene, ep.meta["control_steps"], ep.T, size)
                raw.append(p + r)
                raw_parts.append((p, r))
                Ts.append(ep.T)
        gen_a, vid_a, raw_a = np.array(gen), np.array(vid), np.array(raw)
        fps = scene.default_fps
        T = float(np.mean(Ts))
        rp, rr = np.mean(raw_parts, axis=0)
        print(f"\n== {name}: T = {T:.0f} frames at {fps:g} fps ({T / fps:.1f} s of simulated time)")
        print(
            f"  physics only          {1 / phys_s:7.2f} episodes/s  ({phys_s * 1e3:6.1f} ms/episode)"
        )
        print(
            f"  render {size}² rgb+seg   {1 / gen_a.mean():7.2f} episodes/s  "
            f"({gen_a.mean() * 1e3:6.1f} ms/episode)"
        )
        print(
            f"  render + mp4          {1 / vid_a.mean():7.2f} episodes/s  "
            f"({vid_a.mean() * 1e3:6.1f} ms/episode)"
        )
        print(
            f"  raw limit             {1 / raw_a.mean():7.2f} episodes/s  "
            f"(mj_step {rp * 1e3:.1f} ms + render {rr * 1e3:.1f} ms)"
        )
        print(
            f"  ratio to raw limit    rgb+seg {np.median(raw_a / gen_a):5.1%}   "
            f"with mp4 {np.median(raw_a / vid_a):5.1%}   (median over {len(gen)} seeds)"
        )

        ok = sum(sim_tasks.rollout(scene, s).meta["success"] for s in range(args.seeds))
        print(f"  success               {ok}/{args.seeds} nominal seeds ({ok / args.seeds:.0%})")

        if args.docs:
            frames: dict[int, np.ndarray] = {}
            ep = sim_tasks.rollout(
                scene,
                0,
                render=True,
                image_size=(size, size),
                on_frame=lambda i, rgb, _ent, keep=frames: keep.__setitem__(i, rgb.copy()),
            )
            import mediapy

            for tag, i in (("first", 0), ("last", ep.T - 1)):
                path = ROOT / "docs" / f"sim_{name}_{tag}.png"
                path.parent.mkdir(exist_ok=True)
                mediapy.write_image(str(path), frames[i])
                print(f"  wrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
