"""Benchmark the simulation testbed (a script, not a test: timings never go into tests).

Sections (``--sections``, all by default):

* ``physics``: episodes/s of physics-only rollouts (``render=False``) per scene.
* ``render``: episodes/s with 256² RGB + segmentation, without mp4 and with mp4 written two
  ways: through the encoder thread (``VideoWriter`` with a frame queue, what rollouts use) and
  inline (``queue_size=0``: each frame piped to ffmpeg by the renderer's thread, as before).
  Also the raw limit of the same episodes: ``mj_step`` alone for the same number of physics
  steps plus rendering alone (scene update + RGB pass + segmentation pass + pixel read-back, no
  decoding) for the same number of frames, and each generation speed as a ratio of it. The
  four runs are interleaved per seed, so they share the machine's load of that moment, and the
  mp4s of the two writers are checked byte-identical (sha256).
* ``success``: the task-success rate over ``--seeds`` nominal seeds (default 100).
* ``arm`` (issue 18): per scene and ``--embodiments`` robot (those with a set-up for the scene):
  the bare render rate at ``--size`` (RGB alone, and RGB + segmentation as generation renders),
  the IK's share of a control step (the arm hand's ``ik.solve`` timed inside a physics-only and
  a rendered rollout), and episodes/s with and without mp4 with their ratio to the raw
  physics-plus-render limit (the ``render`` rows). ``physics``, ``render`` and ``success`` also
  run per embodiment.
* ``scaling``: ``watchdog generate --workers 1`` against ``--workers 2`` (each a fresh
  process, as a user runs it) on the ``--workloads``; episodes/s from the summary's
  ``seconds`` (the whole of ``generate_dataset``: scheduling, workers' start-up, shard and
  split writing), the speed-up, and for ``--workers 1`` the CPU of the run's process tree in
  cores (ffmpeg and llvmpipe threads let a serial run use more than one core, which bounds
  the speed-up two workers can give on two cores). With ``--baseline ROOT`` (an older checkout, e.g. ``git
  worktree add /tmp/base HEAD``) ROOT's generator runs too, interleaved run by run with this
  one, and every run's episodes are checked identical to the first's (manifest sha256 of
  every episode and video).

``--docs`` also saves the first and last frames of seed 0 as ``docs/sim_<scene>_{first,last}.png``.

Run: ``MUJOCO_GL=egl .venv/bin/python scripts/bench_sim.py``, e.g. ``--sections scaling render
--baseline /tmp/base --repeats 3``. The machine's load average is printed with the figures:
worker scaling cannot show on cores that other processes are using.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sim_tasks  # noqa: E402  (sets MUJOCO_GL before mujoco is imported)
from sim_tasks._gl import mujoco  # noqa: E402
from sim_tasks.rollout import _renderer  # noqa: E402

# the module (``sim_tasks.rollout`` the attribute is the function)
sim_rollout = importlib.import_module("sim_tasks.rollout")

SECTIONS = ("physics", "render", "success", "arm", "scaling")
# name -> (task, generate arguments, video)
WORKLOADS: dict[str, tuple[str, list[str], bool]] = {
    # 16 episodes: 6 train, 1 calib, 1 test episode of each of the 9 modes
    "table16": ("table_setting", ["--train", "6", "--calib", "1", "--test-per-mode", "1"], False),
    # 8 episodes with mp4 and mask perception: 3 train, 1 calib, nominal + 3 modes in test
    "conveyor8v": (
        "conveyor_sorting",
        [
            *("--train", "3", "--calib", "1", "--test-per-mode", "1"),
            *("--failures", "drop,swap", "--benign", "lighting"),
        ],
        True,
    ),
}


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


def _load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _timed_video_rollout(
    scene: sim_tasks.Scene, seed: int, size: int, path: Path, q: int
) -> tuple[float, float]:
    """(wall, process CPU) seconds of one rendered rollout writing its mp4 with an encoder
    queue of ``q`` frames (ffmpeg's own process is not in the CPU)."""
    old, sim_rollout.VIDEO_QUEUE_FRAMES = sim_rollout.VIDEO_QUEUE_FRAMES, q
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        sim_tasks.rollout(scene, seed, render=True, image_size=(size, size), video_path=path)
        return time.perf_counter() - t0, time.process_time() - c0
    finally:
        sim_rollout.VIDEO_QUEUE_FRAMES = old


def bench_render(name: str, scene: sim_tasks.Scene, episodes: int, size: int) -> None:
    """The ``render`` section for one scene (see the module docstring)."""
    threaded_q = sim_rollout.VIDEO_QUEUE_FRAMES
    # Per seed, interleaved so that the runs share the machine's load at that moment.
    gen: list[float] = []
    inline: list[float] = []
    threaded: list[float] = []
    raw: list[float] = []
    Ts: list[int] = []
    raw_parts: list[tuple[float, float]] = []
    cpu: dict[str, list[float]] = {"gen": [], "inline": [], "thread": [], "raw": []}
    same = True
    with tempfile.TemporaryDirectory() as tmp:
        for s in range(100, 100 + episodes):
            t0, c0 = time.perf_counter(), time.process_time()
            ep = sim_tasks.rollout(scene, s, render=True, image_size=(size, size))
            gen.append(time.perf_counter() - t0)
            cpu["gen"].append(time.process_time() - c0)
            pa, pb = Path(tmp) / f"{s}-inline.mp4", Path(tmp) / f"{s}-thread.mp4"
            for key, out, path, q in (
                ("inline", inline, pa, 0),
                ("thread", threaded, pb, threaded_q),
            ):
                w, c = _timed_video_rollout(scene, s, size, path, q)
                out.append(w)
                cpu[key].append(c)
            same &= _sha(pa) == _sha(pb)
            c0 = time.process_time()
            p, r = raw_limit(scene, ep.meta["control_steps"], ep.T, size)
            cpu["raw"].append(time.process_time() - c0)
            raw.append(p + r)
            raw_parts.append((p, r))
            Ts.append(ep.T)
    gen_a, inl_a, thr_a, raw_a = map(np.array, (gen, inline, threaded, raw))
    cpu_a = {k: np.array(v) for k, v in cpu.items()}
    fps = scene.default_fps
    T = float(np.mean(Ts))
    rp, rr = np.mean(raw_parts, axis=0)
    print(f"\n== {name} render: T = {T:.0f} frames at {fps:g} fps ({T / fps:.1f} s simulated)")
    rows = [
        (f"render {size}² rgb+seg", gen_a, cpu_a["gen"]),
        (f"+ mp4, encoder thread (queue {threaded_q})", thr_a, cpu_a["thread"]),
        ("+ mp4, inline (queue 0, before)", inl_a, cpu_a["inline"]),
    ]
    for label, wall_r, cpu_r in rows:
        # the CPU ratio (this process: main, llvmpipe and encoder threads; not ffmpeg) is the
        # steadier one on a shared machine, where wall time follows the other processes' load
        print(
            f"  {label:36s} {1 / np.median(wall_r):6.2f} episodes/s  ({np.median(wall_r) * 1e3:6.0f} ms)"
            f"  {np.median(raw_a / wall_r):6.1%} of the raw limit"
            f"  (CPU {np.median(cpu_r) * 1e3:6.0f} ms, {np.median(cpu_a['raw'] / cpu_r):6.1%})"
        )
    print(
        f"  {'raw limit':36s} {1 / np.median(raw_a):6.2f} episodes/s  "
        f"(mj_step {rp * 1e3:.0f} ms + render {rr * 1e3:.0f} ms; "
        f"CPU {np.median(cpu_a['raw']) * 1e3:.0f} ms)"
    )
    print(
        f"  medians over {len(gen)} seeds; thread/inline speed {np.median(inl_a / thr_a):.3f}x; "
        f"mp4 bytes identical: {same}; {_load()}"
    )


# ----------------------------------------------------------------------------- arms
def bench_arm(name: str, scene: sim_tasks.Scene, size: int, frames: int, seeds: int) -> None:
    """The ``arm`` section for one scene x embodiment (see the module docstring)."""
    r = _renderer(scene, size, size, False)
    scene.reset(sim_tasks.scene_rng(0))
    d = scene.data
    t0 = time.perf_counter()
    for _ in range(frames):
        r.update(d)
        r.render_rgb()
    rgb_s = (time.perf_counter() - t0) / frames
    _, rend = raw_limit(scene, 0, frames, size)
    ntri = int(scene.model.nmeshface)
    print(
        f"\n== {name} on {scene.embodiment.name}: {ntri} mesh triangles; render {size}²: "
        f"RGB {1 / rgb_s:6.1f} fps, RGB + segmentation {frames / rend:6.1f} fps"
    )
    hand = scene.gripper
    iks = list(getattr(hand, "iks", ()) or [getattr(hand, "ik", None)])  # ALOHA: one per arm
    iks = [ik for ik in iks if ik is not None and hasattr(ik, "solve")]
    if not iks:
        print("  (no IK: mocap-driven)")
        return
    spent = [0.0, 0.0]  # wall, thread CPU

    def timed(solve: Any) -> Any:
        def run(*a: Any, **k: Any) -> Any:
            t, c = time.perf_counter(), time.thread_time()
            try:
                return solve(*a, **k)
            finally:
                spent[0] += time.perf_counter() - t
                spent[1] += time.thread_time() - c

        return run

    for ik in iks:
        ik.solve = timed(ik.solve)
    try:
        for render in (False, True):
            spent[:], wall, thread, steps = [0.0, 0.0], 0.0, 0.0, 0
            for s in range(seeds):
                t0, c0 = time.perf_counter(), time.thread_time()
                ep = sim_tasks.rollout(scene, 200 + s, render=render, image_size=(size, size))
                wall += time.perf_counter() - t0
                thread += time.thread_time() - c0
                steps += ep.meta["control_steps"]
            kind = "rendered" if render else "physics-only"
            # thread CPU (this thread's own work, llvmpipe's rasteriser threads excluded) is
            # the steadier share on a shared machine
            print(
                f"  IK {spent[0] / steps * 1e3:5.3f} ms per control step = "
                f"{spent[0] / wall:5.1%} of a {kind} control step ({wall / steps * 1e3:5.2f} ms)"
                f"; thread CPU {spent[1] / steps * 1e3:5.3f} of {thread / steps * 1e3:5.2f} ms"
                f" = {spent[1] / thread:5.1%}"
            )
    finally:
        for ik in iks:
            del ik.solve  # the instance attribute; the class method shows again


# ----------------------------------------------------------------------------- scaling
def _generate(root: Path, workload: str, workers: int, out: Path) -> dict[str, Any]:
    """One ``watchdog generate`` run of ``root``'s checkout in a fresh process."""
    task, extra, video = WORKLOADS[workload]
    cmd = [sys.executable, "-m", "watchdog.cli", "generate", "--task", task, "--out", str(out)]
    cmd += ["--seed", "0", *extra, "--workers", str(workers)]
    cmd += ["--video"] if video else []
    env = dict(os.environ, PYTHONPATH=str(root), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    t0, c0 = time.perf_counter(), _children_cpu()
    # cwd=root: ``-m`` puts the working directory first on sys.path, before the installed tree
    proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, check=False)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    summary = json.loads(proc.stdout)
    rows = json.loads((out / "manifest.json").read_text())["episodes"]
    digest = hashlib.sha256(
        json.dumps([(r["sha256"], r["video_sha256"]) for r in rows]).encode()
    ).hexdigest()
    return {"seconds": summary["seconds"], "wall": wall, "cpu": cpu,
            "episodes": summary["episodes"], "digest": digest, "load": os.getloadavg()[0]}  # fmt: skip


def _children_cpu() -> float:
    """CPU seconds of the reaped descendants: a run's CLI process, its forkserver and pool
    workers (each reaped by its parent) and their ffmpeg processes."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def cores(workers: int, cpu: float, wall: float) -> str:
    """CPU of a serial run's process tree in cores (its ffmpeg and llvmpipe threads use more
    than one); a pool run's forkserver outlives the CLI unreaped, so its CPU is not counted."""
    return f", CPU {cpu:5.1f} s = {cpu / wall:4.2f} cores" if workers == 1 else ""


def bench_scaling(
    workloads: list[str], workers: list[int], repeats: int, baseline: Path | None
) -> None:
    """The ``scaling`` section (see the module docstring)."""
    roots = [("after", ROOT)] + ([("before", baseline)] if baseline is not None else [])
    runs: dict[tuple[str, str, int], list[dict[str, Any]]] = {}
    digests: dict[str, set[str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(repeats):
            for wl in workloads:
                for tag, root in roots[::-1] if rep % 2 else roots:  # ABBA: no side goes first
                    for w in workers:
                        out = Path(tmp) / f"{wl}-{tag}-{w}-{rep}"
                        r = _generate(root, wl, w, out)
                        runs.setdefault((wl, tag, w), []).append(r)
                        digests.setdefault(wl, set()).add(r["digest"])
    print("\n== worker scaling: watchdog generate, one fresh process per run")
    for wl in workloads:
        task, _, video = WORKLOADS[wl]
        n = runs[(wl, roots[0][0], workers[0])][0]["episodes"]
        print(f"  {wl}: {task}, {n} episodes, {'mp4 + mask' if video else 'no video'}")
        for tag, _ in roots:
            base = runs[(wl, tag, workers[0])]
            for w in workers:
                rs = runs[(wl, tag, w)]
                loads = [r["load"] for r in rs]
                sec = np.median([r["seconds"] for r in rs])
                ratio = np.median(
                    [b["seconds"] / r["seconds"] for b, r in zip(base, rs, strict=True)]
                )
                cpu = np.median([r["cpu"] for r in rs])
                wall = np.median([r["wall"] for r in rs])
                print(
                    f"    {tag:6s} --workers {w}: {n / sec:6.2f} episodes/s  ({sec:6.2f} s; "
                    f"process {wall:6.2f} s{cores(w, cpu, wall)})  "
                    f"{ratio:5.2f}x of --workers {workers[0]}  "
                    f"[load {', '.join(f'{x:.1f}' for x in loads)}]"
                )
        print(f"    every run's episodes and videos identical: {len(digests[wl]) == 1}")
    print(f"  medians over {repeats} repeats (speed-up: median of per-repeat ratios); {_load()}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sections", nargs="*", default=list(SECTIONS), choices=SECTIONS)
    ap.add_argument("--scenes", nargs="*", default=list(sim_tasks.SCENES))
    ap.add_argument(
        "--embodiments", nargs="*", default=["gripper"], help="robots (sim_tasks.EMBODIMENTS)"
    )
    ap.add_argument("--arm-frames", type=int, default=300, help="frames of the arm render rate")
    ap.add_argument("--arm-seeds", type=int, default=3, help="rollouts timing the IK share")
    ap.add_argument("--seeds", type=int, default=100, help="seeds for the success rate")
    ap.add_argument("--physics-episodes", type=int, default=10)
    ap.add_argument("--render-episodes", type=int, default=3)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--workloads", nargs="*", default=list(WORKLOADS), choices=list(WORKLOADS))
    ap.add_argument("--workers", nargs="*", type=int, default=[1, 2])
    ap.add_argument("--repeats", type=int, default=2, help="scaling runs of each setting")
    ap.add_argument("--baseline", type=Path, default=None, help="older checkout to compare")
    ap.add_argument("--docs", action="store_true", help="save docs/sim_<scene>_{first,last}.png")
    args = ap.parse_args()
    size = args.size
    print(
        f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}  mujoco {mujoco.__version__}  image {size}x{size}"
        f"  {os.cpu_count()} CPUs  {_load()}"
    )
    per_scene = {"physics", "render", "success", "arm"} & set(args.sections)
    pairs = [
        (n, e)
        for n in (args.scenes if per_scene else [])
        for e in args.embodiments
        if not sim_tasks.get_embodiment(e).tasks or n in sim_tasks.get_embodiment(e).tasks
    ]
    for name, emb in pairs:
        scene = sim_tasks.make_scene(name, embodiment=emb)
        sim_tasks.rollout(scene, 0, render=True, image_size=(size, size))  # warm-up: GL context
        if emb != "gripper":
            name = f"{name} [{emb}]"
        if "arm" in args.sections:
            bench_arm(name, scene, size, args.arm_frames, args.arm_seeds)
        if "physics" in args.sections:
            t0 = time.perf_counter()
            eps = [sim_tasks.rollout(scene, s) for s in range(args.physics_episodes)]
            phys_s = (time.perf_counter() - t0) / len(eps)
            print(f"\n== {name}: physics only {1 / phys_s:7.2f} episodes/s ({phys_s * 1e3:.1f} ms)")
        if "render" in args.sections:
            bench_render(name, scene, args.render_episodes, size)
        if "success" in args.sections:
            ok = sum(sim_tasks.rollout(scene, s).meta["success"] for s in range(args.seeds))
            print(f"  success {ok}/{args.seeds} nominal seeds ({ok / args.seeds:.0%})")
        if args.docs:
            _save_docs_frames(
                scene.name if emb == "gripper" else f"{scene.name}_{emb}", scene, size
            )
    if "scaling" in args.sections:
        bench_scaling(args.workloads, args.workers, args.repeats, args.baseline)


def _save_docs_frames(name: str, scene: sim_tasks.Scene, size: int) -> None:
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
