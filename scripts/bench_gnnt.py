#!/usr/bin/env python
"""Benchmark GnnT, its ablations and the learned baselines: training time, throughput, latency.

Data: an analytic table-setting-shaped generator (no physics): a gripper carries ``n_objects``
objects one after the other from random start spots to targets fixed relative to a plate
anchor, 15 fps, ≈ 450 steps for 4 objects (C = 5 with the gripper), 480 × 640 images. Nominal
variability: start spots, workspace shift, speed (±20 %), pixel noise. Failures: one object
placed at a wrong offset (a relational misplacement).

Rows, per detector (``--detectors``, each ``name[:preset]``, default ``cpu`` preset):

* ``fit_s``: wall time of ``fit`` on ``--train`` episodes (C = 5), with ``--epochs`` (the
  preset's for ``--full`` detectors, 1 for the rest, so the throughput is measured cheaply);
* ``windows_per_s``: training windows processed per second (epochs run × windows / fit time);
* ``p50_ms`` / ``p99_ms`` / ``p99_min_ms``: per-step ``stream.update`` latency on one thread at
  C = 8, m = 20 (a model fitted for one epoch on C = 8 data; latency does not depend on
  training), raw and discounting preemption (see :func:`latency`);
* ``aupr`` / ``mcc``: step-level AUPR and max MCC on ``--test`` nominal + misplacement
  episodes, for a sanity check of the trained detector (meaningful only for full fits).

With ``--data DIR`` the training and check episodes come from a generated dataset instead (its
train split, first ``--train`` episodes, and its test split).

Usage::

    .venv/bin/python scripts/bench_gnnt.py                       # gnnt full, the rest 1 epoch
    .venv/bin/python scripts/bench_gnnt.py --full all --train 40  # everything fully trained
    .venv/bin/python scripts/bench_gnnt.py --detectors gnnt:cpu --json out.json
    .venv/bin/python scripts/bench_gnnt.py --detectors gnnt:cpu --data runs/gnnt100/data
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from watchdog.core.episode import NOMINAL, Episode
from watchdog.detectors.registry import make_detector
from watchdog.evaluation.metrics import average_precision, max_mcc

IMAGE_SIZE = (480, 640)  # (H, W)
FPS = 15.0
ALL = [
    "gnnt",
    "gnnt-traj",
    "gnnt-transformer-only",
    "gnnt-gnn-only",
    "gnnt-mlp",
    "gnnt-random-edges",
    "gnnt-flow",
    "ae-recon",
    "logpzo",
    "lopo",
]


def _segment(p0: np.ndarray, p1: np.ndarray, n: int) -> np.ndarray:
    s = 0.5 - 0.5 * np.cos(np.pi * np.arange(n) / n)
    return p0[None] + s[:, None] * (p1 - p0)[None]


def table_episode(
    seed: int, n_objects: int = 4, offset: tuple[float, float] | None = None, which: int = 0
) -> Episode:
    """One table-setting-shaped episode; ``offset`` (px) misplaces object ``which``."""
    rng = np.random.default_rng([seed, 0])
    shift = rng.uniform(-20, 20, size=2)
    speed = rng.uniform(0.8, 1.2)
    anchor = np.array([320.0, 200.0]) + shift
    xs = np.linspace(120, 520, n_objects)
    starts = [np.array([x, 400.0]) + shift + rng.uniform(-15, 15, size=2) for x in xs]
    rel = [np.array([(k - (n_objects - 1) / 2) * 70.0, (-1) ** k * 25.0]) for k in range(n_objects)]
    targets = [anchor + r + rng.uniform(-2, 2, size=2) for r in rel]
    if offset is not None:
        targets[which] = targets[which] + np.asarray(offset)
    home = anchor + np.array([0.0, 150.0])
    n_move, n_carry = max(8, round(45 / speed)), max(8, round(55 / speed))
    grip: list[np.ndarray] = []
    objs: list[list[np.ndarray]] = [[] for _ in range(n_objects)]
    pos = [s.copy() for s in starts]
    g = home.copy()
    onset = None
    for k in range(n_objects):
        legs: list[tuple[np.ndarray, bool]] = [(pos[k], False), (targets[k], True)]
        for seg_to, carry in legs:
            seg = _segment(g if not carry else pos[k], seg_to, n_carry if carry else n_move)
            if carry and offset is not None and k == which:
                onset = sum(len(x) for x in grip) + 1  # first step that departs from nominal
            grip.append(seg)
            for j in range(n_objects):
                objs[j].append(seg if (carry and j == k) else np.repeat(pos[j][None], len(seg), 0))
            g = seg_to.copy()
        pos[k] = targets[k].copy()
    tail = np.vstack([_segment(g, home, n_move), home[None]])
    grip.append(tail)
    for j in range(n_objects):
        objs[j].append(np.repeat(pos[j][None], len(tail), 0))
    P = np.concatenate([np.stack([np.vstack(o) for o in objs], 1), np.vstack(grip)[:, None]], 1)
    T = P.shape[0]
    P = P + np.random.default_rng([seed, 1]).normal(0, 0.5, size=P.shape)
    labels = np.zeros(T, np.int8)
    if onset is not None:
        labels[onset:] = 1
    names = (*(f"obj{k}" for k in range(n_objects)), "gripper")
    return Episode(
        task=f"table_like_{n_objects}",
        entity_names=names,
        entity_classes=np.arange(n_objects + 1),
        positions=P,
        valid=np.ones((T, n_objects + 1), bool),
        labels=labels,
        image_size=IMAGE_SIZE,
        fps=FPS,
        failure=NOMINAL if onset is None else "misplacement",
        onset_step=onset,
        seed=seed,
        episode_id=f"table-{seed}" + ("" if onset is None else "-misplaced"),
    )


def dataset(n_train: int, n_test: int, n_objects: int = 4, seed: int = 0):
    train = [table_episode(seed * 100_000 + i, n_objects) for i in range(n_train)]
    rng = np.random.default_rng([seed, 5])
    test = [table_episode(seed * 100_000 + 50_000 + i, n_objects) for i in range(n_test)]
    for i in range(n_test):
        ang = rng.uniform(0, 2 * np.pi)
        off = (45 * np.cos(ang), 45 * np.sin(ang))
        test.append(
            table_episode(seed * 100_000 + 70_000 + i, n_objects, off, int(rng.integers(n_objects)))
        )
    return train, test


def latency(spec: str, seed: int, steps: int, passes: int = 3) -> dict[str, float]:
    """Per-step ``stream.update`` latency at C = 8 (7 objects + gripper), one thread.

    The stream runs ``passes`` times over the same episode: ``p50_ms``/``p99_ms`` are the raw
    percentiles of all steps, ``p99_min_ms`` the 99th percentile of each step's minimum over
    the passes, which discounts preemption by other processes on a shared machine.
    """
    import torch

    name, _, preset = spec.partition(":")
    train, _ = dataset(3, 0, n_objects=7, seed=seed + 1)
    det = make_detector(name, preset=preset or "cpu", epochs=1, progress=False)
    det.fit(train)
    ep = train[0]
    n = min(steps, ep.T)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        runs = []
        for _ in range(passes):
            st = det.stream(ep)
            times = []
            for k in range(n):
                t0 = time.perf_counter()
                st.update(ep.positions[k], ep.valid[k])
                times.append(time.perf_counter() - t0)
            runs.append(times[5:])  # the first steps include lazy initialisation
    finally:
        torch.set_num_threads(threads)
    ms = np.array(runs) * 1e3  # (passes, steps)
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "p99_min_ms": float(np.percentile(ms.min(0), 99)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--detectors", nargs="*", default=ALL)
    ap.add_argument(
        "--full",
        nargs="*",
        default=["gnnt"],
        help="trained with the preset's epochs ('all' = every one)",
    )
    ap.add_argument("--epochs", type=int, default=1, help="epochs for the non-full detectors")
    ap.add_argument("--train", type=int, default=100)
    ap.add_argument("--test", type=int, default=10, help="nominal and as many failure episodes")
    ap.add_argument("--latency-steps", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--threads", type=int, default=None, help="torch threads for training")
    ap.add_argument(
        "--data",
        default=None,
        help="a generated dataset (e.g. watchdog generate --task table_setting): train on the "
        "first --train episodes of its train split and check on its test split, instead of "
        "the analytic generator",
    )
    a = ap.parse_args(argv)
    import torch

    if a.threads:
        torch.set_num_threads(a.threads)

    if a.data:
        from watchdog.formats import load_episodes

        train = load_episodes(a.data, "train")
        if len(train) < a.train:
            ap.error(f"--data {a.data}: {len(train)} train episodes, fewer than --train {a.train}")
        train, test = train[: a.train], load_episodes(a.data, "test")
    else:
        train, test = dataset(a.train, a.test, seed=a.seed)
    Ts = [ep.T for ep in train]
    print(
        f"data: {len(train)} train episodes, T {min(Ts)}..{max(Ts)} (mean {np.mean(Ts):.0f}), "
        f"C={train[0].C}; torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"load average {os.getloadavg()[0]:.1f}",
        flush=True,
    )
    rows = []
    for spec in a.detectors:
        name, _, preset = spec.partition(":")
        preset = preset or "cpu"
        full = "all" in a.full or name in a.full or spec in a.full
        params = {"progress": a.progress, "seed": a.seed}
        if not full:
            params["epochs"] = a.epochs
        det = make_detector(name, preset=preset, **params)
        t0, c0 = time.perf_counter(), time.process_time()
        det.fit(train)
        fit_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        history = det.history_  # type: ignore[attr-defined]
        epochs_run = len(history)
        windows_seen = sum(h["windows"] for h in history)  # per epoch, as fit() drew them
        scores = [det.score(ep) for ep in test]
        y = np.concatenate([ep.labels for ep in test])
        s = np.concatenate(scores)
        lat = latency(f"{name}:{preset}", a.seed, a.latency_steps)
        row = {
            "detector": name,
            "preset": preset,
            "full": full,
            "epochs_run": epochs_run,
            "fit_s": round(fit_s, 1),
            "fit_cpu_s": round(cpu_s, 1),
            "windows_per_s": round(windows_seen / fit_s),
            **{k: round(v, 2) for k, v in lat.items()},
            "aupr": round(average_precision(y, s), 3),
            "mcc": round(max_mcc(y, s), 3),
            "final_val_loss": history[-1]["val_loss"],
        }
        row["load_avg"] = round(os.getloadavg()[0], 1)  # other processes on the machine
        rows.append(row)
        print(json.dumps(row), flush=True)
    cols = [
        "detector",
        "preset",
        "full",
        "epochs_run",
        "fit_s",
        "fit_cpu_s",
        "windows_per_s",
        "p50_ms",
        "p99_ms",
        "p99_min_ms",
        "aupr",
        "mcc",
    ]
    print("\n| " + " | ".join(cols) + " |\n|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join(str(r[c]) for c in cols) + " |")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
