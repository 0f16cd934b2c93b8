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
* ``aupr``: step-level AUPR (``sklearn.metrics.average_precision_score``) on the analytic toy
  misplacement task (``watchdog.synthetic.toy_dataset``), several dataset seeds, detectors at
  their defaults and with preset ``scene``.

Pinned to one core (thread env vars are set before NumPy loads). Detectors are listed in
:data:`DETECTORS` (name -> constructor); add an entry to benchmark another one::

    .venv/bin/python scripts/bench_detectors.py --detectors tpc,ap-rms --sections latency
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from watchdog.detector import BaseDetector  # noqa: E402
from watchdog.episode import Episode  # noqa: E402
from watchdog.tpc import TPC, TPCCorrelation, TPCProjection  # noqa: E402
from watchdog.trajectory_baselines import APRMS, APFrechet, SoftDTW  # noqa: E402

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

    from watchdog.synthetic import toy_dataset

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
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
