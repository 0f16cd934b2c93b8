"""Few-shot curve with several draws per size (issue #17 item 4, docs/sensitivity.md section 4).

The paper's Fig. 8 asks how each detector does with few demonstrations. For each training size
``n`` and draw ``d``, the training episodes are a random subset of the dataset's train split,
drawn by ``numpy.random.default_rng([SEED, n, d])``, so every detector sees the same subsets.
Each detector (default constructor, default model seed, one torch thread) is fitted on the
subset and scores the full test split. The step AUPR per failure mode comes from
``scripts/sensitivity_table.py``'s pooling (a mode's episodes with every nominal and benign test
episode; "all" pools everything).

A size equal to the whole train split has one subset, so it is fitted once and that result
stands for each of its draws: the fits are deterministic (same data, same model seed), and
refitting would repeat the same numbers.

Outputs, under ``OUT`` (resumable: a fit whose score file exists is not redone):

- ``scores/DET-nN-dD.npz``: the benchmark's score-file layout (no threshold: alarms are off, so
  FAR rows are not meaningful and are left out).
- ``few_shot.json``: per detector, size and draw, the subset indices and every mode's AUPR.

Usage::

    python scripts/few_shot_curve.py --data D7 --out R [--sizes 5,10,25,40] [--draws 3] \
        [--detectors tpc,tpc-time,logpzo:cpu,ae-recon:cpu]
    python scripts/few_shot_curve.py --plot docs/few_shot_sensitivity.png R_table R_conveyor \
        --json-out docs/few_shot_sensitivity.json   # both runs' per-draw records in one file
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
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import sensitivity_table  # (the per-mode AUPR's one implementation, next to this script)

from watchdog.detectors.registry import make_detector
from watchdog.evaluation.benchmark import parse_detector
from watchdog.evaluation.pipeline import score_all, write_scores
from watchdog.formats import load_episodes

DETECTORS = ("tpc", "tpc-time", "logpzo:cpu", "ae-recon:cpu")
SIZES = (5, 10, 25, 40)


def subset(seed: int, n: int, d: int, n_train: int) -> list[int]:
    """Draw ``d`` of size ``n``: sorted train indices from ``default_rng([seed, n, d])``."""
    rng = np.random.default_rng([seed, n, d])
    return sorted(int(i) for i in rng.choice(n_train, size=n, replace=False))


def aupr_by_mode(path: Path) -> dict[str, float]:
    """Step AUPR per failure mode and "all", by sensitivity_table's pooling (no FAR rows)."""
    rows, _ = sensitivity_table.rows([str(path)])
    name = path.stem
    return {m: float(d[name]) for m, d in rows.items() if not m.startswith("FAR")}


def run_one(spec: str, sub: list[int], train, test, path: Path) -> float:
    """Fit ``spec`` on the train episodes ``sub``, score the test split, write ``path``."""
    name, preset = parse_detector(spec)
    det = make_detector(name, preset=preset)
    t0 = time.perf_counter()
    det.fit([train[i] for i in sub])
    scores = score_all(det, test)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_scores(path, test, scores, float("inf"))  # AUPR only: no calibrated threshold
    return time.perf_counter() - t0


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Every detector × size × draw on one dataset; returns (and writes) the JSON record."""
    train, test = load_episodes(args.data, "train"), load_episodes(args.data, "test")
    task = json.loads((args.data / "manifest.json").read_text())["config"]["task"]
    sizes = [int(s) for s in args.sizes.split(",")]
    rec: dict[str, Any] = {"task": task, "data": str(args.data), "seed": args.seed, "results": {}}
    old = args.out / "few_shot.json"
    if old.is_file():  # a later run adds detectors (or replaces them): keep the others
        prev = json.loads(old.read_text())
        if (prev["task"], prev["seed"]) != (task, args.seed):
            sys.exit(f"{old}: holds task {prev['task']} seed {prev['seed']}; use another --out")
        rec["results"] = prev["results"]
    for spec in args.detectors.split(","):
        rec["results"][spec] = {}
        for n in sizes:
            if not 1 <= n <= len(train):
                sys.exit(f"--sizes: {n} is outside [1, {len(train)}] training episodes")
            for d in range(args.draws):
                full = n == len(train)  # one subset: fitted once (draw 0), reused
                sub = subset(args.seed, n, 0 if full else d, len(train))
                path = (
                    args.out / "scores" / f"{spec.replace(':', '-')}-n{n}-d{0 if full else d}.npz"
                )
                fit_s = None
                if not path.is_file():
                    fit_s = run_one(spec, sub, train, test, path)
                aupr = aupr_by_mode(path)
                rec["results"][spec].setdefault(str(n), []).append(
                    {"draw": d, "train_indices": sub, "aupr": aupr, "seconds": fit_s}
                )
                took = "kept" if fit_s is None else f"{fit_s:.0f} s"
                print(f"[{task}] {spec} n={n} d={d}: all={aupr['all']:.3f} ({took})", flush=True)
                write_json(args.out / "few_shot.json", rec)
    return rec


def write_json(path: Path, rec: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(rec, indent=1))
    tmp.replace(path)  # atomic


def summary(
    rec: dict[str, Any], mode: str = "all"
) -> dict[str, dict[int, tuple[float, float, int]]]:
    """Mean, sample sd (ddof 1) and number of distinct subsets of ``mode``'s AUPR over draws.

    A size with one distinct subset (the whole train split) has sd 0 by construction.
    """
    out: dict[str, dict[int, tuple[float, float, int]]] = {}
    for spec, by_n in rec["results"].items():
        for n, draws in by_n.items():
            v = np.array([r["aupr"][mode] for r in draws])
            k = len({tuple(r["train_indices"]) for r in draws})
            sd = float(v.std(ddof=1)) if k > 1 else 0.0
            out.setdefault(spec, {})[int(n)] = (float(v.mean()), sd, k)
    return out


def print_table(recs: list[dict[str, Any]], mode: str = "all") -> None:
    """Markdown: one row per task and detector, mean ± sd of ``mode``'s step AUPR per size.

    The number of draws per detector is in the detector cell; a size with a single subset
    (the whole train split) shows its one value, without an sd.
    """
    sizes = sorted({int(n) for r in recs for by_n in r["results"].values() for n in by_n})
    print("| task | detector | " + " | ".join(f"n={n}" for n in sizes) + " |")
    print("|---" * (len(sizes) + 2) + "|")
    for r in recs:
        s = summary(r, mode)
        best = {n: max(v[n][0] for v in s.values() if n in v) for n in sizes}
        for spec, v in s.items():
            cells = []
            for n in sizes:
                if n not in v:
                    cells.append("–")
                    continue
                m, sd, k = v[n]
                cell = f"{m:.2f} ± {sd:.2f}" if k > 1 else f"{m:.2f}"
                cells.append(f"**{cell}**" if m == best[n] else cell)
            draws = max(len(d) for d in r["results"][spec].values())
            print(f"| {r['task']} | {spec} ({draws} draws) | " + " | ".join(cells) + " |")


def plot(path: Path, recs: list[dict[str, Any]]) -> None:
    """One panel per task: mean step AUPR against n, with ±sd error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(recs), figsize=(5.2 * len(recs), 4), squeeze=False)
    for ax, r in zip(axes[0], recs, strict=True):
        s = summary(r)
        for i, (spec, v) in enumerate(s.items()):
            ns = sorted(v)
            dx = 0.35 * (i - (len(s) - 1) / 2)  # side by side, so the error bars stay apart
            m = [v[n][0] for n in ns]
            sd = [v[n][1] for n in ns]
            draws = max(len(d) for d in r["results"][spec].values())
            ax.errorbar(
                [n + dx for n in ns],
                m,
                yerr=sd,
                marker="o",
                capsize=3,
                label=f"{spec} ({draws} draws)",
            )
        ax.set_title(f"{r['task']} (tuning seed {r['seed']})")
        ax.set_xlabel("training demonstrations n (the largest: the whole train split)")
        ax.set_ylabel("step AUPR (mean ± sd)")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)  # atomic


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="dataset directory (train/test .h5)")
    ap.add_argument("--out", type=Path, help="run directory (resumable)")
    ap.add_argument("--detectors", default=",".join(DETECTORS))
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)))
    ap.add_argument("--draws", type=int, default=3)
    ap.add_argument("--seed", type=int, default=7, help="first entry of the draws' rng seed")
    ap.add_argument("--plot", type=Path, help="write this figure from the run dirs given after")
    ap.add_argument("--json-out", type=Path, help="write the runs' records to this one JSON")
    ap.add_argument("--mode", default="all", help='the table\'s failure mode (default "all")')
    ap.add_argument("runs", nargs="*", type=Path, help="run dirs or --json-out files to table")
    args = ap.parse_args()
    torch.set_num_threads(1)  # a shared machine
    recs = []
    if args.data is not None:
        if args.out is None:
            sys.exit("--out is required with --data")
        recs.append(run(args))
    for p in args.runs:  # a run directory, or a --json-out file (a list of runs)
        got = json.loads((p / "few_shot.json" if p.is_dir() else p).read_text())
        recs += got if isinstance(got, list) else [got]
    if not recs:
        sys.exit("nothing to do: pass --data and --out, or run directories")
    print_table(recs, args.mode)
    if args.plot is not None:
        plot(args.plot, recs)
    if args.json_out is not None:
        write_json(args.json_out, recs)


if __name__ == "__main__":
    main()
