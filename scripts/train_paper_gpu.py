#!/usr/bin/env python
"""GnnT's paper preset end to end on a GPU, next to the ``cpu`` preset (issue 21, item 2).

For each task: generate 100 training episodes (``watchdog benchmark`` makes the dataset once,
in ``OUT/TASK/data``), then, per ``--precisions`` entry, one ``watchdog benchmark`` run of
``--detectors`` on ``--device`` (one fit per detector: ``--bands max --persist 1``, no
out-of-fold refits). The summary gives, per task, precision and detector: the device it
trained on, epochs run, mean seconds per epoch and windows per epoch (``model.json``
history), the whole fit time, and the step AUPR and max-MCC (``results.json``). Running fp32
next to bf16 (or fp16) measures whether mixed precision keeps the metrics.

Usage (on a machine with a GPU)::

    .venv/bin/python scripts/train_paper_gpu.py --out runs/gpu --workers 8
    .venv/bin/python scripts/train_paper_gpu.py --out runs/gpu --precisions fp32 bf16 \\
        --tasks table_setting

A CPU smoke run on an existing dataset (``--data``, one task)::

    .venv/bin/python scripts/train_paper_gpu.py --out /tmp/g --device cpu \\
        --tasks toy_pick_place --data DIR --detectors gnnt:tiny --precisions fp32 bf16
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from watchdog.cli import main as watchdog


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 3)


def _rows(run: Path, task: str, precision: str) -> list[dict]:
    """One summary row per detector of a benchmark run directory."""
    results = json.loads((run / "results.json").read_text())
    rows = []
    for r in results["results"]:
        meta = json.loads(
            (run / "models" / r["detector"].replace(":", "-") / "model.json").read_text()
        )
        hist = meta["history"]
        rows.append(
            {
                "task": task,
                "precision": precision,
                "detector": r["detector"],
                "device": meta.get("training", {}).get("device"),
                "epochs": len(hist),
                "s_per_epoch": round(statistics.mean(h["seconds"] for h in hist), 2),
                "windows_per_epoch": int(statistics.mean(h["windows"] for h in hist)),
                "fit_s": round(r["fit_seconds"], 1),
                "aupr": _round(r["step"]["aupr"]),
                "max_mcc": _round(r["step"]["max_mcc"]),
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--tasks", nargs="*", default=["table_setting", "conveyor_sorting"])
    ap.add_argument("--detectors", nargs="*", default=["gnnt:paper", "gnnt:cpu"])
    ap.add_argument("--precisions", nargs="*", default=["fp32", "bf16"])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--train", type=int, default=100)
    ap.add_argument("--workers", type=int, default=1, help="generation workers")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data", type=Path, default=None, help="an existing dataset (one task)")
    a = ap.parse_args(argv)
    if a.data is not None and len(a.tasks) != 1:
        ap.error("--data needs exactly one --tasks entry")
    rows: list[dict] = []
    for task in a.tasks:
        data = a.data if a.data is not None else a.out / task / "data"
        for precision in a.precisions:
            run = a.out / task / precision
            code = watchdog(
                [
                    "benchmark", "--task", task, "--data", str(data), "--out", str(run),
                    "--detectors", ",".join(a.detectors), "--train", str(a.train),
                    "--seed", str(a.seed), "--workers", str(a.workers),
                    "--bands", "max", "--persist", "1",
                    "--device", a.device, "--precision", precision,
                ]
            )  # fmt: skip
            if code != 0:
                print(f"watchdog benchmark failed on {task} / {precision} (exit {code})")
                return code
            rows += _rows(run, task, precision)
    cols = list(rows[0]) if rows else []
    table = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    table += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
    print("\n".join(table))
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "summary.json").write_text(json.dumps(rows, indent=2))
    (a.out / "summary.md").write_text("\n".join(table) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
