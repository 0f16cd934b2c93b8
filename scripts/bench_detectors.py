#!/usr/bin/env python
"""Benchmark the trajectory detectors: per-step stream latency, fit scaling, toy AUPR (not a test).

Sections (``--sections``, default all):

* ``latency``: fit on K experts of a synthetic C-entity, T-step task, then feed held-out episodes
  one step at a time through ``stream()`` and time every ``update``; p50 / p99 in ms per step,
  wall clock and thread CPU time (the latter excludes preemption by other processes, which on
  a shared 2-core VM can add ~10-20 ms to 1-2 % of the steps). Each number is the median over
  ``--repeats`` episodes.
* ``fit``: fit time against K (at T) and against T (at K = ``--fit-k-at-t``); median of
  ``--repeats`` fits.
* ``kcurve`` (not in the default list): TPC against the number of experts K
  (``--kcurve-ks``, default 10 ... 1,000 synthetic experts of ``bench_episode`` at T): fit
  seconds, the first ``stream()`` call's seconds (it builds the index's cell grid) and per-step
  ``stream().update`` p50 / p99, wall and thread CPU (``--kcurve-tests`` held-out episodes),
  for each ``--kcurve-detectors``. With ``--kcurve-baseline DIR`` the same curve is measured on
  the checkout in DIR (a ``git worktree`` of the old code) in one run, one K at a time
  alternating old and new (so load drifts hit both), with the after/before ratios, and the
  old and new fitted statistics, stream scores and per-entity attributions are compared
  (sha256 of their bytes: bit for bit).
* ``aupr``: step-level AUPR (``sklearn.metrics.average_precision_score``) on the analytic toy
  misplacement task (``watchdog.testing.toy.toy_dataset``), several dataset seeds, detectors at
  their defaults and with preset ``scene``.

* ``fidel`` (not in the default list; needs MuJoCo rendering): the video baseline
  (:mod:`watchdog.detectors.fidel`). Rolls out ``--fidel-k`` nominal table-setting episodes with video at
  ``--fidel-size``, fits ``fidel`` at its defaults, then feeds held-out episodes (one nominal, one
  camera shift) frame by frame through ``stream().push_frame`` and reports the per-step wall
  time: p50 / p99 over the *scored* frames (``t % frame_stride == 0``: features + exact EMDs),
  the mean over all steps (held steps cost nothing), the feature time per frame, and the EMDs
  solved per scored frame against the window's candidates (lower-bound pruning). Also the fit
  time (memory + leave-one-out statistics).
* ``fidel-data`` (stopgap until ``watchdog generate --video`` exists): writes a small native
  dataset with videos into ``--fidel-data-out`` (train/calib/test.h5 + videos/), failures made
  with plan hooks (misplacement 6-10 cm, missed object, fork/knife swap; onset at the frame of
  the relevant release / task start) and benign variations (distractor, camera shift, lighting),
  so ``watchdog benchmark --data DIR --detectors tpc,fidel`` can run on it.

Pinned to one core (thread env vars are set before NumPy loads). Detectors are listed in
:data:`DETECTORS` (name -> constructor); add an entry to benchmark another one::

    .venv/bin/python scripts/bench_detectors.py --detectors tpc,ap-rms --sections latency
    .venv/bin/python scripts/bench_detectors.py --sections fidel --fidel-k 20
    .venv/bin/python scripts/bench_detectors.py --sections kcurve --kcurve-baseline /tmp/base
    .venv/bin/python scripts/bench_detectors.py --sections fidel-data --fidel-data-out runs/vid
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402  (after the thread settings)

#: The package to benchmark: this checkout, or another (``--kcurve-baseline`` runs the K-curve
#: of an older checkout, e.g. a ``git worktree``, through this variable in a subprocess).
ROOT = Path(os.environ.get("BENCH_DETECTORS_ROOT", Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(ROOT))

from watchdog.core.episode import Episode  # noqa: E402
from watchdog.detectors.base import BaseDetector  # noqa: E402
from watchdog.detectors.tpc import TPC, TPCCorrelation, TPCProjection  # noqa: E402
from watchdog.detectors.trajectory import APRMS, APFrechet, SoftDTW  # noqa: E402

#: name -> constructor of an unfitted detector (with ``preset`` -> from_preset(preset)).
DETECTORS: dict[str, Callable[..., BaseDetector]] = {
    "tpc": TPC,
    "tpc-proj": TPCProjection,
    "tpc-corr": TPCCorrelation,
    "ap-rms": APRMS,
    "ap-frechet": APFrechet,
    "soft-dtw": SoftDTW,
}


def make(name: str, preset: str | None = None) -> BaseDetector:
    ctor = DETECTORS[name]
    if preset is None:
        return ctor()
    return ctor.from_preset(preset)  # type: ignore[attr-defined, no-any-return]


# ----------------------------------------------------------------------------- synthetic task
def bench_episode(seed: int, C: int = 8, T: int = 600, jitter: float = 0.1) -> Episode:
    """A C-entity pick-and-place episode of about T steps (C - 1 objects and a gripper).

    The gripper visits each object in turn and carries it to its target (targets fixed relative
    to an anchor); start spots, a global shift, the speed (±``jitter``) and pixel noise vary.
    ``jitter = 0`` gives exactly T steps.
    """
    rng = np.random.default_rng([seed, 17])
    n_obj = C - 1
    shift = rng.uniform(-12, 12, size=2)
    anchor = np.array([128.0, 100.0]) + shift
    ang = np.linspace(0.15 * np.pi, 0.85 * np.pi, n_obj)
    starts = np.stack([128 + 100 * np.cos(ang), 120 + 100 * np.sin(ang)], 1)
    starts = starts + shift + rng.uniform(-6, 6, size=starts.shape)
    targets = anchor + np.stack([np.linspace(-90, 90, n_obj), np.full(n_obj, -40.0)], 1)
    targets = targets + rng.uniform(-1, 1, size=targets.shape)
    home = anchor + np.array([0.0, 60.0])
    n_seg = 2 * n_obj + 1
    T_eff = round(T * rng.uniform(1 - jitter, 1 + jitter)) if jitter > 0 else T
    bounds = np.linspace(0, T_eff - 1, n_seg + 1).round().astype(int)
    pos = np.zeros((T_eff, C, 2))
    obj = starts.copy()
    g = home.copy()
    waypoints = []
    for i in range(n_obj):
        waypoints += [(obj[i], None), (targets[i], i)]
    waypoints.append((home, None))
    for s, (goal, carried) in enumerate(waypoints):
        a, b = bounds[s], bounds[s + 1] + (1 if s == n_seg - 1 else 0)
        n = b - a
        u = 0.5 - 0.5 * np.cos(np.pi * np.arange(n) / max(n - 1 if s == n_seg - 1 else n, 1))
        path = g[None] + u[:, None] * (goal - g)[None]
        pos[a:b, :n_obj] = obj[None]
        pos[a:b, -1] = path
        if carried is not None:
            pos[a:b, carried] = path
            obj[carried] = goal
        g = goal.copy()
    pos += rng.normal(0, 0.3, size=pos.shape)
    return Episode(
        task="bench_pick_place",
        entity_names=(*(f"obj{i}" for i in range(n_obj)), "gripper"),
        entity_classes=np.arange(C),
        positions=pos,
        valid=np.ones((T_eff, C), bool),
        labels=np.zeros(T_eff, np.int8),
        image_size=(256, 256),
        fps=30.0,
        seed=seed,
        episode_id=f"bench-{seed}",
    )


# ----------------------------------------------------------------------------- sections
def bench_latency(names: list[str], K: int, T: int, C: int, repeats: int) -> dict[str, dict]:
    experts = [bench_episode(i, C, T) for i in range(K)]
    tests = [bench_episode(10_000 + i, C, T, jitter=0.0) for i in range(repeats)]
    out = {}
    for name in names:
        det = make(name).fit(experts)
        rows: dict[str, list[float]] = {k: [] for k in ("p50", "p99", "mean", "cpu_p50", "cpu_p99")}
        for ep in tests:
            stream = det.stream(ep)
            wall, cpu = np.empty(ep.T), np.empty(ep.T)
            for t in range(ep.T):
                c0, t0 = time.thread_time(), time.perf_counter()
                stream.update(ep.positions[t], ep.valid[t])
                wall[t], cpu[t] = time.perf_counter() - t0, time.thread_time() - c0
            rows["p50"].append(np.percentile(wall, 50) * 1e3)
            rows["p99"].append(np.percentile(wall, 99) * 1e3)
            rows["mean"].append(wall.mean() * 1e3)
            rows["cpu_p50"].append(np.percentile(cpu, 50) * 1e3)
            rows["cpu_p99"].append(np.percentile(cpu, 99) * 1e3)
        out[name] = {f"{k}_ms": float(np.median(v)) for k, v in rows.items()}
        r = out[name]
        print(
            f"latency {name:11s} C={C} K={K} T={T}: wall p50 {r['p50_ms']:.3f} p99 "
            f"{r['p99_ms']:.3f} | thread-CPU p50 {r['cpu_p50_ms']:.3f} p99 {r['cpu_p99_ms']:.3f} "
            "ms per step",
            flush=True,
        )
    return out


def _fit_time(name: str, experts: list[Episode], repeats: int) -> tuple[float, float]:
    """Median (wall, process CPU) seconds of ``repeats`` fits."""
    wall, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        make(name).fit(experts)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.median(wall)), float(np.median(cpu))


def bench_fit(
    names: list[str], Ks: list[int], Ts: list[int], T: int, K_at_T: int, C: int, repeats: int
) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for name in names:
        vs_k = {}
        for K in Ks:
            vs_k[K] = _fit_time(name, [bench_episode(i, C, T) for i in range(K)], repeats)
            print(
                f"fit {name:11s} K={K:4d} T={T}: wall {vs_k[K][0]:.3f} s, cpu {vs_k[K][1]:.3f} s",
                flush=True,
            )
        vs_t = {}
        for TT in Ts:
            vs_t[TT] = _fit_time(name, [bench_episode(i, C, TT) for i in range(K_at_T)], repeats)
            print(
                f"fit {name:11s} K={K_at_T} T={TT:4d}: wall {vs_t[TT][0]:.3f} s, "
                f"cpu {vs_t[TT][1]:.3f} s",
                flush=True,
            )
        out[name] = {"vs_K": vs_k, "vs_T": vs_t}
    return out


def bench_aupr(names: list[str], seeds: list[int], n_train: int, n_test: int) -> dict[str, dict]:
    from sklearn.metrics import average_precision_score

    from watchdog.testing.toy import toy_dataset

    out: dict[str, dict] = {}
    for preset in (None, "scene"):
        for name in names:
            if preset is not None and not hasattr(DETECTORS[name], "from_preset"):
                continue
            try:
                make(name, preset)
            except Exception:
                continue
            key = name if preset is None else f"{name}[{preset}]"
            vals = []
            for seed in seeds:
                nom, fail = toy_dataset(n_train + n_test, n_test, seed=seed)
                test = nom[n_train:] + fail
                det = make(name, preset).fit(nom[:n_train])
                s = np.concatenate([det.score(ep) for ep in test])
                y = np.concatenate([ep.labels for ep in test])
                vals.append(float(average_precision_score(y, s)))
            out[key] = {"per_seed": vals, "median": float(np.median(vals))}
            print(
                f"aupr {key:18s} median {np.median(vals):.3f}  per seed "
                + " ".join(f"{v:.3f}" for v in vals),
                flush=True,
            )
    return out


# ----------------------------------------------------------------------------- FIDeL (video)
FIDEL_FAILURES = ("misplacement", "missed_object", "swap")
FIDEL_BENIGN = ("distractor", "camera_shift", "lighting")
_SCENE: dict[str, object] = {}


def _video_episode(job: tuple[str, int, str, int, str]) -> Episode | None:
    """Roll out one table-setting episode with video; None when the injection did not take.

    ``job = (mode, seed, out_dir, image_side, episode_id)``; mode is ``nominal``, a failure of
    :data:`FIDEL_FAILURES` or a benign variation of :data:`FIDEL_BENIGN`. The video is written
    to ``out_dir/videos/<episode_id>.mp4`` and recorded as ``meta["video"]`` relative to
    ``out_dir``.
    """
    import zlib

    import sim_tasks
    from sim_tasks.mjcf import Distractor, SceneVariation

    mode, seed, out_dir, side, eid = job
    if "scene" not in _SCENE:
        _SCENE["scene"] = sim_tasks.make_scene("table_setting")
    scene = _SCENE["scene"]
    rng = np.random.default_rng([seed, 1, zlib.crc32(mode.encode())])
    hook, variation, onset_of = None, None, None
    objs = ["plate", "fork", "knife", "glass"]
    if mode == "misplacement":
        obj = objs[int(rng.integers(4))]
        ang, mag = rng.uniform(0, 2 * np.pi), rng.uniform(0.06, 0.10)
        off = (mag * np.cos(ang), mag * np.sin(ang), 0.0)

        def hook(plan, _scene, obj=obj, off=off):  # type: ignore[no-untyped-def]
            plan.offset_target(obj, off)

        def onset_of(events, obj=obj):  # type: ignore[no-untyped-def]
            return next(e["frame"] for e in events if e["event"] == "release" and e["obj"] == obj)
    elif mode == "missed_object":
        k = int(rng.integers(4))

        def hook(plan, _scene, k=k):  # type: ignore[no-untyped-def]
            plan.remove(plan.objects[k])

        def onset_of(events, k=k):  # type: ignore[no-untyped-def]
            return next(
                e["frame"]
                for e in events
                if (e["event"] == "task_start" and e["task"] == k) or e["event"] == "done"
            )
    elif mode == "swap":

        def hook(plan, _scene):  # type: ignore[no-untyped-def]
            plan.swap_targets("fork", "knife")

        def onset_of(events):  # type: ignore[no-untyped-def]
            return next(
                e["frame"]
                for e in events
                if e["event"] == "release" and e["obj"] in ("fork", "knife")
            )
    elif mode == "distractor":
        x, y = rng.uniform(-0.35, -0.2), rng.uniform(0.12, 0.25)
        size = tuple(float(v) for v in rng.uniform(0.025, 0.045, size=3))
        rgba = (*(float(v) for v in rng.uniform(0.1, 0.9, size=3)), 1.0)
        variation = SceneVariation(
            distractors=(
                Distractor("clutter", size=size, pos=(x, y, size[2]), rgba=rgba, collide=False),
            )
        )
    elif mode == "camera_shift":
        d = rng.uniform(-1, 1, size=3)
        shift = tuple(float(v) for v in 0.06 * d / np.linalg.norm(d))
        variation = SceneVariation(camera_shift=shift)
    elif mode == "lighting":
        variation = SceneVariation(
            light_scale=float(rng.choice([rng.uniform(0.4, 0.6), rng.uniform(1.4, 1.7)]))
        )
    elif mode != "nominal":
        raise ValueError(f"unknown mode {mode!r}")
    rel = f"videos/{eid}.mp4"
    path = Path(out_dir) / rel
    ep = sim_tasks.rollout(
        scene,  # type: ignore[arg-type]
        seed,
        render=True,
        image_size=(side, side),
        video_path=path,
        plan_hook=hook,
        variation=variation,
        episode_id=eid,
    )
    failed = mode in FIDEL_FAILURES
    if bool(ep.meta["success"]) == failed:
        path.unlink(missing_ok=True)
        return None
    changes: dict[str, object] = {"meta": {**ep.meta, "video": rel, "bench_mode": mode}}
    if failed:
        onset = min(int(onset_of(ep.meta["events"])), ep.T - 1)  # type: ignore[misc]
        changes |= {
            "failure": mode,
            "onset_step": onset,
            "labels": (np.arange(ep.T) >= onset).astype(np.int8),
        }
    return ep.replace(**changes)


def make_video_dataset(
    out: Path, n_train: int, n_calib: int, n_per_mode: int, side: int, workers: int
) -> dict[str, int]:
    """Write train/calib/test.h5 (+ videos/) of table-setting episodes; returns split sizes."""
    import multiprocessing as mp

    from watchdog.io.atomic import atomic_write_json
    from watchdog.io.dataset import write_split

    out.mkdir(parents=True, exist_ok=True)
    plan = {"train": [("nominal", n_train)], "calib": [("nominal", n_calib)]}
    plan["test"] = [("nominal", n_per_mode)] + [
        (m, n_per_mode) for m in FIDEL_FAILURES + FIDEL_BENIGN
    ]
    base = {"train": 0, "calib": 10_000, "test": 20_000}
    sizes = {}
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool:
        for split, wants in plan.items():
            eps: list[Episode] = []
            for mode, n in wants:
                got: list[Episode] = []
                seed = base[split] + 1000 * (FIDEL_FAILURES + FIDEL_BENIGN + ("nominal",)).index(
                    mode
                )
                while len(got) < n:
                    jobs = [
                        (mode, seed + i, str(out), side, f"{split}-{mode}-{seed + i}")
                        for i in range(n - len(got))
                    ]
                    seed += len(jobs)
                    got += [ep for ep in pool.map(_video_episode, jobs) if ep is not None]
                eps += got
                print(f"fidel-data {split}: {len(got)} {mode}", flush=True)
            sizes[split] = write_split(
                out / f"{split}.h5", eps, meta={"source": "bench_detectors fidel-data"}
            )
    atomic_write_json(
        out / "manifest.json", {"source": "scripts/bench_detectors.py fidel-data", "sizes": sizes}
    )
    return sizes


def bench_fidel(K: int, side: int, repeats: int, workers: int) -> dict[str, float]:
    """Fit ``fidel`` on K rendered nominal episodes and time ``push_frame`` per step."""
    import tempfile

    import ot

    from watchdog.detectors.fidel import FIDeL
    from watchdog.io.video import read_frames

    with tempfile.TemporaryDirectory() as d:
        import multiprocessing as mp

        jobs = [("nominal", i, d, side, f"n{i}") for i in range(K)]
        jobs += [("nominal", 500 + i, d, side, f"t{i}") for i in range(repeats)]
        jobs += [("camera_shift", 600 + i, d, side, f"c{i}") for i in range(repeats)]
        with mp.get_context("spawn").Pool(workers) as pool:
            eps = [ep.replace(root=d) for ep in pool.map(_video_episode, jobs) if ep is not None]
        train, tests = eps[:K], eps[K:]
        c0, t0 = time.process_time(), time.perf_counter()
        det = FIDeL().fit(train)
        fit_s, fit_cpu = time.perf_counter() - t0, time.process_time() - c0
        k = det.frame_stride
        n_emd = [0]
        real = ot.emd2

        def counting(*a, **kw):  # type: ignore[no-untyped-def]
            n_emd[0] += 1
            return real(*a, **kw)

        scored, scored_cpu, every, feat, emds, cands = [], [], [], [], [], []
        ot.emd2 = counting
        try:
            for ep in tests:
                frames = read_frames(ep.video_path())  # type: ignore[arg-type]
                t0 = time.perf_counter()
                det._extract(frames[::k])
                feat.append((time.perf_counter() - t0) / len(frames[::k]))
                stream = det.stream(ep)
                for t in range(ep.T):
                    n0 = n_emd[0]
                    c0, t0 = time.thread_time(), time.perf_counter()
                    stream.push_frame(frames[t])  # type: ignore[attr-defined]
                    dt = time.perf_counter() - t0
                    every.append(dt)
                    if t % k == 0:
                        scored.append(dt)
                        scored_cpu.append(time.thread_time() - c0)
                        emds.append(n_emd[0] - n0)
                        cands.append(len(det._candidates(t)))
        finally:
            ot.emd2 = real
    out = {
        "K": K,
        "image_side": side,
        "memory_frames": len(det.mem_index_),
        "fit_s": fit_s,
        "fit_cpu_s": fit_cpu,
        "scored_p50_ms": float(np.percentile(scored, 50) * 1e3),
        "scored_p99_ms": float(np.percentile(scored, 99) * 1e3),
        "scored_cpu_p50_ms": float(np.percentile(scored_cpu, 50) * 1e3),
        "scored_cpu_p99_ms": float(np.percentile(scored_cpu, 99) * 1e3),
        "per_step_mean_ms": float(np.mean(every) * 1e3),
        "features_ms_per_frame": float(np.median(feat) * 1e3),
        "emds_per_scored_frame": float(np.mean(emds)),
        "candidates_per_scored_frame": float(np.mean(cands)),
    }
    print(
        f"fidel K={K} {side}² (memory {out['memory_frames']} frames): fit {fit_s:.1f} s | scored "
        f"frame wall p50 {out['scored_p50_ms']:.1f} p99 {out['scored_p99_ms']:.1f} ms, thread-CPU "
        f"p50 {out['scored_cpu_p50_ms']:.1f} p99 {out['scored_cpu_p99_ms']:.1f} ms | mean per step "
        f"{out['per_step_mean_ms']:.2f} ms (stride {k}) | features {out['features_ms_per_frame']:.2f}"
        f" ms/frame | EMDs {out['emds_per_scored_frame']:.1f} of {out['candidates_per_scored_frame']:.0f}"
        " candidates per scored frame",
        flush=True,
    )
    return out


# ----------------------------------------------------------------------------- TPC K-curve
def kcurve_point(name: str, K: int, T: int, C: int, n_tests: int) -> dict[str, object]:
    """Fit ``name`` on K experts; per-step stream latency on ``n_tests`` held-out episodes.

    Returns timings and, for the identity check against another checkout, a digest of the
    fitted statistics and of the test scores (sha256 of their bytes).
    """
    import hashlib

    experts = [bench_episode(i, C, T) for i in range(K)]
    tests = [bench_episode(10_000 + i, C, T, jitter=0.0) for i in range(n_tests)]
    t0 = time.perf_counter()
    det = make(name).fit(experts)
    fit_s = time.perf_counter() - t0
    wall, cpu, scores, rows, setup = [], [], [], [], []
    for ep in tests:
        t0 = time.perf_counter()
        stream = det.stream(ep)  # the first one builds the index's stream structures
        setup.append(time.perf_counter() - t0)
        for t in range(ep.T):
            c0, t0 = time.thread_time(), time.perf_counter()
            scores.append(stream.update(ep.positions[t], ep.valid[t]))
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            rows.append(stream.entity_scores_)  # type: ignore[attr-defined]
    h = hashlib.sha256(np.asarray(scores, dtype=np.float64).tobytes())
    h.update(np.asarray(rows, dtype=np.float64).tobytes())  # the per-entity attribution too
    for key in sorted(det._state()):  # fitted statistics (mu_, sigma_, segments, corr_ref_)
        h.update(np.ascontiguousarray(det._state()[key]).tobytes())
    return {
        "fit_s": fit_s,
        "first_stream_s": setup[0],
        "p50_ms": float(np.percentile(wall, 50) * 1e3),
        "p99_ms": float(np.percentile(wall, 99) * 1e3),
        "cpu_p50_ms": float(np.percentile(cpu, 50) * 1e3),
        "cpu_p99_ms": float(np.percentile(cpu, 99) * 1e3),
        "digest": h.hexdigest(),
    }


def _kcurve_subprocess(root: Path, name: str, K: int, T: int, C: int, n_tests: int) -> dict:
    """:func:`kcurve_point` in a fresh interpreter importing the package from ``root``."""
    import subprocess

    code = (
        "import json, sys; sys.argv = ['bench']; import bench_detectors as b; "
        f"print(json.dumps(b.kcurve_point({name!r}, {K}, {T}, {C}, {n_tests})))"
    )
    env = {**os.environ, "BENCH_DETECTORS_ROOT": str(root)}
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=Path(__file__).resolve().parent,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def _kcurve_line(r: dict) -> str:
    return (
        f"fit {r['fit_s']:7.2f} s, first stream {r['first_stream_s']:.2f} s, step p50 "
        f"{r['p50_ms']:.3f} p99 {r['p99_ms']:.3f} ms "
        f"(thread-CPU {r['cpu_p50_ms']:.3f} / {r['cpu_p99_ms']:.3f})"
    )


def bench_kcurve(
    names: list[str],
    Ks: list[int],
    T: int,
    C: int,
    n_tests: int,
    baseline: Path | None,
    baseline_max_k: int,
) -> dict[str, dict]:
    here = Path(__file__).resolve().parents[1]
    out: dict[str, dict] = {}
    for name in names:
        rows = {}
        for K in Ks:
            rows[K] = row = {"new": _kcurve_subprocess(here, name, K, T, C, n_tests)}
            print(f"kcurve {name:8s} K={K:5d} T={T} new: {_kcurve_line(row['new'])}", flush=True)
            if baseline is not None and K <= baseline_max_k:
                row["old"] = _kcurve_subprocess(baseline, name, K, T, C, n_tests)
                row["identical"] = row["old"]["digest"] == row["new"]["digest"]
                print(
                    f"kcurve {name:8s} K={K:5d} T={T} old: {_kcurve_line(row['old'])} | fit "
                    f"new/old {row['new']['fit_s'] / row['old']['fit_s']:.2f}, step p50 new/old "
                    f"{row['new']['p50_ms'] / row['old']['p50_ms']:.2f}, identical "
                    f"{row['identical']}",
                    flush=True,
                )
        out[name] = rows
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--detectors", default=",".join(DETECTORS))
    ap.add_argument("--sections", default="latency,fit,aupr")
    ap.add_argument("--C", type=int, default=8)
    ap.add_argument("--K", type=int, default=100)
    ap.add_argument("--T", type=int, default=600)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fit-ks", default="10,25,50,100")
    ap.add_argument("--fit-ts", default="150,300,600,1200")
    ap.add_argument("--fit-k-at-t", type=int, default=25)
    ap.add_argument("--aupr-seeds", default="1,2,3,4,5")
    ap.add_argument("--aupr-train", type=int, default=20)
    ap.add_argument("--aupr-test", type=int, default=20)
    ap.add_argument("--fidel-k", type=int, default=20, help="fidel: nominal episodes to fit on")
    ap.add_argument("--fidel-size", type=int, default=256, help="fidel: rendered image side, px")
    ap.add_argument("--fidel-workers", type=int, default=2, help="fidel: rollout processes")
    ap.add_argument("--fidel-data-out", type=Path, default=Path("runs/fidel_data"))
    ap.add_argument("--fidel-data-sizes", default="30,20,8", help="train,calib,test-per-mode")
    ap.add_argument("--kcurve-ks", default="10,25,50,100,250,500,1000")
    ap.add_argument("--kcurve-detectors", default="tpc-proj,tpc")
    ap.add_argument("--kcurve-tests", type=int, default=2, help="kcurve: held-out episodes")
    ap.add_argument(
        "--kcurve-baseline", type=Path, help="kcurve: also measure the checkout in this directory"
    )
    ap.add_argument(
        "--kcurve-baseline-max-k",
        type=int,
        default=10**9,
        help="kcurve: largest K measured on the baseline (its fit is quadratic in K)",
    )
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args(argv)
    names = [n for n in args.detectors.split(",") if n]
    unknown = [n for n in names if n not in DETECTORS]
    if unknown:
        ap.error(f"unknown detectors {unknown}; known: {list(DETECTORS)}")
    sections = set(args.sections.split(","))
    results: dict[str, object] = {"C": args.C, "K": args.K, "T": args.T}
    if "latency" in sections:
        results["latency"] = bench_latency(names, args.K, args.T, args.C, args.repeats)
    if "fit" in sections:
        ks = [int(k) for k in args.fit_ks.split(",")]
        ts = [int(t) for t in args.fit_ts.split(",")]
        results["fit"] = bench_fit(names, ks, ts, args.T, args.fit_k_at_t, args.C, args.repeats)
    if "aupr" in sections:
        seeds = [int(s) for s in args.aupr_seeds.split(",")]
        results["aupr"] = bench_aupr(names, seeds, args.aupr_train, args.aupr_test)
    if "kcurve" in sections:
        results["kcurve"] = bench_kcurve(
            [n for n in args.kcurve_detectors.split(",") if n],
            [int(k) for k in args.kcurve_ks.split(",")],
            args.T,
            args.C,
            args.kcurve_tests,
            args.kcurve_baseline,
            args.kcurve_baseline_max_k,
        )
    if "fidel" in sections:
        results["fidel"] = bench_fidel(
            args.fidel_k, args.fidel_size, args.repeats, args.fidel_workers
        )
    if "fidel-data" in sections:
        n_train, n_calib, n_mode = (int(v) for v in args.fidel_data_sizes.split(","))
        results["fidel-data"] = make_video_dataset(
            args.fidel_data_out, n_train, n_calib, n_mode, args.fidel_size, args.fidel_workers
        )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
