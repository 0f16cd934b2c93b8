#!/usr/bin/env python
"""Benchmark the torch detectors' training window pipeline and fit throughput, tree against tree.

Two figures per detector (``--detectors``, each ``name[:preset]``, default ``gnnt:cpu`` and
``ae-recon:cpu``), on the analytic table-setting data of ``scripts/bench_gnnt.py``:

* ``pipeline_wps``: training windows per second of the window pipeline alone, as ``fit`` runs
  it: one epoch order (``WindowTensors.epoch_order``) and every batch of the epoch gathered,
  reading the entries the detector's loss reads (GnnT: the distinct frames, their inverse,
  progress and targets; the window baselines: the windows). No model.
* ``fit_wps``: training windows per second of a whole ``fit`` (``scripts/bench_gnnt.py``'s
  ``windows_per_s``: windows drawn over all epochs / fit wall time), after a warm-up fit in the
  same process so that imports are not counted; ``fit_cpu_wps`` divides by the process's CPU
  time instead, which other processes on a shared machine disturb less (with ``--threads 1``).

``--trees A B ...`` runs each source tree (a checkout or ``git worktree`` of this repository)
in its own subprocess (``PYTHONPATH=tree``), alternating the trees ``--repeats`` times so that
the machine's load falls on all of them alike, and prints medians and the ratio of each tree to
the first. The data always come from this script's own tree. Before/after in one run::

    git worktree add /tmp/base HEAD~1
    .venv/bin/python scripts/bench_training.py --trees /tmp/base . --threads 1
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
GNNT_KEYS = ("fpos", "fvalid", "inv", "progress", "y", "yv")
WINDOW_KEYS = ("x", "xv")


def _dataset(n_train: int) -> list:
    import importlib.util

    spec = importlib.util.spec_from_file_location("_bench_gnnt", HERE / "bench_gnnt.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    saved = list(sys.path)
    spec.loader.exec_module(mod)  # it puts its own tree first on sys.path: undo that
    sys.path[:] = saved
    train, _ = mod.dataset(n_train, 0)
    return train


def _pipeline_wps(det, train: list, reps: int) -> float:
    """Windows/s of epoch order + all batch gathers of one epoch (median of ``reps``)."""
    import torch

    from watchdog.detectors.kernels import end_effector_mask
    from watchdog.detectors.torch_detector import WindowTensors
    from watchdog.detectors.windows import build_windows

    cfg = det.resolved_config()
    m, L = det._window_spec(cfg)
    names = train[0].entity_names
    ws = build_windows(
        train, m, L, max(ep.T for ep in train), cfg.train_stride, cfg.frame,
        end_effector_mask(names),
    )  # fmt: skip
    keys = GNNT_KEYS if det.name.startswith("gnnt") else WINDOW_KEYS
    data = WindowTensors(ws, torch.device("cpu"))
    gen = torch.Generator().manual_seed(0)
    rates = []
    for _ in range(reps):
        t0 = time.perf_counter()
        perm = data.epoch_order(cfg.segment, gen)
        if cfg.max_windows_per_epoch is not None:
            perm = perm[: cfg.max_windows_per_epoch]
        for b in range(0, len(perm), cfg.batch_size):
            batch = data.batch(perm[b : b + cfg.batch_size])
            for k in keys:
                batch[k]
        rates.append(len(perm) / (time.perf_counter() - t0))
    return statistics.median(rates)


def _fit_wps(spec: str, train: list, epochs: int) -> tuple[float, float]:
    """(windows per wall second, windows per CPU second of this process) of one fit."""
    from watchdog.detectors.registry import make_detector

    name, _, preset = spec.partition(":")
    make_detector(name, preset=preset or "cpu", epochs=1, progress=False).fit(train[:3])  # warm
    det = make_detector(name, preset=preset or "cpu", epochs=epochs, progress=False)
    t0, c0 = time.perf_counter(), time.process_time()
    det.fit(train)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    windows = sum(h["windows"] for h in det.history_)
    return windows / wall, windows / cpu


def worker(a: argparse.Namespace) -> dict:
    import torch

    if a.threads:
        torch.set_num_threads(a.threads)
    import watchdog
    from watchdog.detectors.registry import make_detector

    train = _dataset(a.train)
    out = {"tree": str(Path(watchdog.__file__).resolve().parents[1])}
    for spec in a.detectors:
        name, _, preset = spec.partition(":")
        det = make_detector(name, preset=preset or "cpu", progress=False)
        out[spec] = {"pipeline_wps": _pipeline_wps(det, train, a.reps)}
        if a.fit_epochs:
            out[spec]["fit_wps"], out[spec]["fit_cpu_wps"] = _fit_wps(spec, train, a.fit_epochs)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--detectors", nargs="*", default=["gnnt:cpu", "ae-recon:cpu"])
    ap.add_argument("--trees", nargs="*", default=[str(HERE.parent)])
    ap.add_argument("--train", type=int, default=40, help="training episodes")
    ap.add_argument("--reps", type=int, default=5, help="pipeline epochs per measurement")
    ap.add_argument("--fit-epochs", type=int, default=1, help="0 skips the fit figure")
    ap.add_argument("--repeats", type=int, default=2, help="alternations of the trees")
    ap.add_argument("--threads", type=int, default=None, help="torch threads")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.worker:
        print(json.dumps(worker(a)))
        return 0
    runs: dict[str, list[dict]] = {t: [] for t in a.trees}
    args = ["--detectors", *a.detectors, "--train", str(a.train), "--reps", str(a.reps)]
    args += ["--fit-epochs", str(a.fit_epochs)]
    if a.threads:
        args += ["--threads", str(a.threads)]
    for _ in range(a.repeats):
        for tree in a.trees:
            env = {**os.environ, "PYTHONPATH": str(Path(tree).resolve())}
            cmd = [sys.executable, __file__, "--worker", *args]
            res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            row = json.loads(res.stdout.strip().splitlines()[-1])
            runs[tree].append(row)
            print(json.dumps(row), flush=True)
    table = []
    for spec in a.detectors:
        for key in ("pipeline_wps", "fit_wps", "fit_cpu_wps"):
            if key != "pipeline_wps" and not a.fit_epochs:
                continue
            med = [statistics.median(r[spec][key] for r in runs[t]) for t in a.trees]
            table.append((spec, key, med))
    print("\n| detector | figure | " + " | ".join(a.trees) + " | ratio to first |")
    print("|---|---|" + "---|" * len(a.trees) + "---|")
    for spec, key, med in table:
        ratios = ", ".join(f"{m / med[0]:.2f}x" for m in med[1:])
        print(f"| {spec} | {key} | " + " | ".join(f"{m:,.0f}" for m in med) + f" | {ratios} |")
    print(f"\nload average {os.getloadavg()[0]:.1f}; medians of {a.repeats} alternations")
    if a.json:
        Path(a.json).write_text(json.dumps({"runs": runs}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
