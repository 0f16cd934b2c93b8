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
* ``windows_per_s``: training windows processed per second (epochs run × windows / fit time),
  after an untimed warm-up fit so that one-time imports are not counted;
* ``p50_ms`` / ``p99_ms`` / ``p99_min_ms``: per-step ``stream.update`` latency on one thread at
  the largest ``--latency-entities`` C (default 8), m = 20 (a model fitted for one epoch on
  data with C entities; latency does not depend on training), raw and discounting preemption
  (see :func:`latency`);
* ``aupr`` / ``mcc``: step-level AUPR and max MCC on ``--test`` nominal + misplacement
  episodes, for a sanity check of the trained detector (meaningful only for full fits).

A second table gives the latency at every ``--latency-entities`` C (default 5 and 8) with the
largest |stream − score| over the streamed steps, and the thread CPU time per step
(``cpu_p50_ms``/``cpu_p99_ms``, which leaves out time preempted by other processes). With ``--baseline-rev REV`` the GnnT stream
of git revision REV runs on the same fitted model, interleaved step by step, and the
after/before ratios are printed (one run, same load for both).

With ``--data DIR`` the training and check episodes come from a generated dataset instead (its
train split, first ``--train`` episodes, and its test split).

Usage::

    .venv/bin/python scripts/bench_gnnt.py                       # gnnt full, the rest 1 epoch
    .venv/bin/python scripts/bench_gnnt.py --full all --train 40  # everything fully trained
    .venv/bin/python scripts/bench_gnnt.py --detectors gnnt:cpu --json out.json
    .venv/bin/python scripts/bench_gnnt.py --detectors gnnt:cpu --data runs/gnnt100/data
    .venv/bin/python scripts/bench_gnnt.py --detectors gnnt:paper gnnt:cpu --full none \
        --epochs 1 --train 8 --test 2 --latency-steps 300 --baseline-rev b73f9f0
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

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


def baseline_stream(rev: str) -> Any:
    """The ``_GnnTStream`` class of ``watchdog/detectors/gnnt/detector.py`` at git ``rev``.

    That file and ``watchdog/detectors/gnnt/stream.py`` (the incremental parts it imports),
    both read with ``git show``, are loaded as modules of their own, next to the current
    package (the rest of ``watchdog`` comes from the working tree), so the old and the new
    stream run on the same fitted model, interleaved step by step in one process.
    """
    root = Path(__file__).resolve().parents[1]
    tag = "".join(c if c.isalnum() else "_" for c in rev)
    folder = Path(tempfile.mkdtemp())

    def load(path: str, name: str, replace: dict[str, str]) -> Any:
        src = subprocess.run(
            ["git", "show", f"{rev}:{path}"], cwd=root, check=True, capture_output=True, text=True
        ).stdout
        for old, new in replace.items():
            src = src.replace(old, new)
        (folder / f"{name}.py").write_text(src)
        spec = importlib.util.spec_from_file_location(name, folder / f"{name}.py")
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod  # dataclasses look their module up while it loads
        spec.loader.exec_module(mod)
        return mod

    stream = f"gnnt_stream_{tag}"
    try:
        load("watchdog/detectors/gnnt/stream.py", stream, {})
        replace = {"watchdog.detectors.gnnt.stream": stream}
    except subprocess.CalledProcessError:  # a revision from before stream.py
        replace = {}
    return load("watchdog/detectors/gnnt/detector.py", f"gnnt_detector_{tag}", replace)._GnnTStream


def latency(
    spec: str, seed: int, steps: int, C: int = 8, passes: int = 3, baseline: Any = None
) -> dict[str, dict[str, float]]:
    """Per-step ``stream.update`` latency at C entities (C − 1 objects + gripper), one thread.

    The stream runs ``passes`` times over the same episode: ``p50_ms``/``p99_ms`` are the raw
    percentiles of all steps, ``p99_min_ms`` the 99th percentile of each step's minimum over
    the passes, which discounts preemption by other processes on a shared machine;
    ``cpu_p50_ms``/``cpu_p99_ms`` the same percentiles of the thread's CPU time per step
    (``time.thread_time``: time spent preempted is not counted). ``max_abs_vs_score`` is the largest |stream − score| over the steps streamed.

    With ``baseline`` (a stream class taking ``(detector, template)``, e.g. from
    :func:`baseline_stream`), it runs on the same fitted model, interleaved step by step with
    the current stream (alternating which goes first), so both see the same machine load.
    Returns ``{"current": ..., "baseline": ...}`` (the latter only with ``baseline``).
    """
    import torch

    name, _, preset = spec.partition(":")
    train, _ = dataset(3, 0, n_objects=C - 1, seed=seed + 1)
    det = make_detector(name, preset=preset or "cpu", epochs=1, progress=False)
    det.fit(train)
    ep = train[0]
    n = min(steps, ep.T)
    batch = det.score(ep)[:n]
    makers: dict[str, Any] = {"current": det.stream}
    if baseline is not None:
        makers["baseline"] = lambda e: baseline(det, e)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    times = {k: np.zeros((passes, n)) for k in makers}
    cpu = {k: np.zeros((passes, n)) for k in makers}
    out = {k: np.zeros(n) for k in makers}
    try:
        for r in range(passes):
            streams = {k: make(ep) for k, make in makers.items()}
            for k in range(n):
                order = list(streams) if k % 2 == 0 else list(streams)[::-1]
                for key in order:
                    t0, c0 = time.perf_counter(), time.thread_time()
                    out[key][k] = streams[key].update(ep.positions[k], ep.valid[k])
                    times[key][r, k] = time.perf_counter() - t0
                    cpu[key][r, k] = time.thread_time() - c0
    finally:
        torch.set_num_threads(threads)
    res = {}
    for key, t in times.items():
        ms = t[:, 5:] * 1e3  # the first steps include lazy initialisation
        cms = cpu[key][:, 5:] * 1e3
        res[key] = {
            "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)),
            "p99_min_ms": float(np.percentile(ms.min(0), 99)),
            "cpu_p50_ms": float(np.percentile(cms, 50)),
            "cpu_p99_ms": float(np.percentile(cms, 99)),
            "max_abs_vs_score": float(np.abs(out[key] - batch).max()),
        }
    return res


def warm_up(train: list[Episode]) -> None:
    """Fit a tiny GnnT on two short episodes, untimed: the imports a first fit does."""
    short = [ep.prefix(min(ep.T, 60)) for ep in train[:2]]
    make_detector("gnnt", preset="tiny", epochs=1).fit(short)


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
    ap.add_argument("--latency-passes", type=int, default=3, help="passes over the latency episode")
    ap.add_argument(
        "--latency-entities",
        type=int,
        nargs="*",
        default=[5, 8],
        help="entity counts C (objects + gripper) of the latency episodes; the main table "
        "gives the largest",
    )
    ap.add_argument(
        "--baseline-rev",
        default=None,
        help="a git revision whose GnnT stream (watchdog/detectors/gnnt/detector.py) is timed "
        "against the current one, interleaved in the same run (GnnT family only)",
    )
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
    base = baseline_stream(a.baseline_rev) if a.baseline_rev else None
    # One-time imports are not training throughput: the first fit of a process imports
    # torch_geometric (GATv2Conv) and, through use_deterministic_algorithms, torch._inductor,
    # about 6 s here, which fit_s would otherwise charge to the first detector.
    warm_up(train)
    rows, lat_rows = [], []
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
        lat: dict[str, float] = {}
        for C in sorted(a.latency_entities):
            res = latency(
                f"{name}:{preset}",
                a.seed,
                a.latency_steps,
                C=C,
                passes=a.latency_passes,
                baseline=base if name.startswith("gnnt") else None,
            )
            for impl, r in res.items():
                lat_rows.append({"detector": name, "preset": preset, "C": C, "stream": impl, **r})
                print(json.dumps(lat_rows[-1]), flush=True)
            lat = {k: res["current"][k] for k in ("p50_ms", "p99_ms", "p99_min_ms")}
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
    lcols = ["detector", "preset", "C", "stream", "p50_ms", "p99_ms", "p99_min_ms"]
    lcols += ["cpu_p50_ms", "cpu_p99_ms"]
    print("\nPer-step stream latency (one thread); max |stream - score| over the steps streamed")
    print("\n| " + " | ".join([*lcols, "max_abs_vs_score"]) + " |\n|" + "---|" * (len(lcols) + 1))
    for r in lat_rows:
        cells = [str(round(r[c], 2)) if isinstance(r[c], float) else str(r[c]) for c in lcols]
        print("| " + " | ".join([*cells, f"{r['max_abs_vs_score']:.2g}"]) + " |")
    if base is not None:
        print("\nafter / before (current / baseline " + str(a.baseline_rev) + ")")
        for r in lat_rows:
            if r["stream"] != "baseline":
                continue
            cur = next(
                x
                for x in lat_rows
                if x["stream"] == "current"
                and (x["detector"], x["preset"], x["C"]) == (r["detector"], r["preset"], r["C"])
            )
            ratios = ", ".join(
                f"{c} {cur[c] / r[c]:.2f}"
                for c in ("p50_ms", "p99_ms", "p99_min_ms", "cpu_p50_ms", "cpu_p99_ms")
            )
            print(f"  {r['detector']}:{r['preset']} C={r['C']}: {ratios}")
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "latency": lat_rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
