"""The paper's Table 3 from several benchmark runs (the library of ``watchdog ablation``).

Table 3 (appendix A.3) reports, per task, step-level TPR, TNR, AUPR and MCC of GnnT and its
architecture ablations (Transformer only, GNN only, MLP) as mean ± standard deviation over
random seeds. A benchmark run (``watchdog benchmark --model-seed S``) is one seed; this module
pools the ``results.json`` of several runs, groups them by (task, detector) and writes

- ``ablation.md``: the Table-3-shaped table, then the same columns for the other GnnT variants
  (Tables 1, 2, 4) and every other detector present, in percent, best mean per column in bold;
- ``ablation.json``: the per-seed values and their mean and standard deviation.

``watchdog report --results DIR`` renders the same tables from ``ablation.json``
(:func:`ablation_sections` of its ``cells``).

TPR, TNR and MCC are at the conformal threshold of each run (§3.4), AUPR is threshold-free,
as in the paper's Table 3. The standard deviation is the sample one (ddof = 1); a cell with a
single run, or of a detector without a seed (TPC, AP-RMS: every run gives the same value),
shows the mean alone. Equal printed means are all bold.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.errors import ConfigError, DatasetError
from watchdog.io.atomic import atomic_write_bytes, atomic_write_json, read_json

__all__ = [
    "METRICS",
    "TABLE3_ROWS",
    "ablation_markdown",
    "ablation_sections",
    "aggregate",
    "load_runs",
    "write_ablation",
]

#: (column label, key in a record's "step" block), the four columns of Table 3.
METRICS: tuple[tuple[str, str], ...] = (
    ("TPR ↑", "tpr"),
    ("TNR ↑", "tnr"),
    ("AUPR ↑", "aupr"),
    ("MCC ↑", "mcc"),
)

#: Detector name -> row label of Table 3, in the paper's row order.
TABLE3_ROWS: dict[str, str] = {
    "gnnt": "GnnT",
    "gnnt-transformer-only": "Transformer only",
    "gnnt-gnn-only": "GNN only",
    "gnnt-mlp": "MLP",
}

#: Labels (and order) of the rows of the second table; other detectors follow by name.
OTHER_ROWS: dict[str, str] = {
    "gnnt-traj": "Trajectory transformer (no graph, Table 1)",
    "gnnt-random-edges": "Random edges (no edge model, Table 2)",
    "gnnt-flow": "Density head, normalizing flow (Table 4)",
    "ae-recon": "AE-Recon (C.2)",
    "logpzo": "logpZO (C.2)",
    "lopo": "lopO (C.2)",
}

#: Task column order of Table 3 (waste sorting first); the conveyor scene is its sim analogue.
TASK_ORDER = ("conveyor_sorting", "table_setting")
TASK_LABELS = {
    "conveyor_sorting": "Conveyor-sorting",
    "table_setting": "Table-setting",
}


def load_runs(dirs: Sequence[str | Path]) -> list[dict[str, Any]]:
    """Read ``results.json`` of each benchmark directory (one-line errors otherwise)."""
    if not dirs:
        raise ConfigError("ablation: no benchmark directories given")
    runs = []
    for d in dirs:
        f = Path(d) / "results.json"
        if not f.is_file():
            raise DatasetError(f"{d}: no results.json (run 'watchdog benchmark --out {d}' first)")
        res = read_json(f)
        for key in ("task", "alpha", "results"):
            if key not in res:
                raise DatasetError(f"{f}: missing key {key!r}; not a benchmark results.json")
        res["_dir"] = str(d)
        runs.append(res)
    alphas = {float(r["alpha"]) for r in runs}
    if len(alphas) > 1:
        # TPR/TNR/MCC depend on α through the threshold: averaging them over α is meaningless.
        raise ConfigError(f"ablation: runs were calibrated at different alpha {sorted(alphas)}")
    return runs


def aggregate(runs: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """Group the runs' records by task and detector.

    Returns:
        ``{task: {detector: {"seeds": [...], "runs": [...], metric: {"values": [...],
        "mean": m, "std": s}}}}``; values are fractions in [0, 1] (None where undefined, which
        the mean and std skip), std is None with fewer than two values or no seed.
    """
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for run in runs:
        for rec in run["results"]:
            det = rec["detector"]
            cell = out.setdefault(run["task"], {}).setdefault(
                det, {"seeds": [], "runs": [], **{k: {"values": []} for _, k in METRICS}}
            )
            # a detector without a seed (TPC, AP-RMS) repeats the same value in every run
            cell["seeds"].append(rec.get("model_seed", run.get("model_seed")))
            cell["runs"].append(run.get("_dir"))
            for _, k in METRICS:
                v = rec["step"].get(k)
                cell[k]["values"].append(None if v is None or not math.isfinite(v) else float(v))
    for dets in out.values():
        for cell in dets.values():
            seeded = any(x is not None for x in cell["seeds"])
            for _, k in METRICS:
                vals = np.array([v for v in cell[k]["values"] if v is not None], dtype=float)
                cell[k]["mean"] = float(vals.mean()) if vals.size else None
                cell[k]["std"] = float(vals.std(ddof=1)) if vals.size >= 2 and seeded else None
    return out


def _base(detector: str) -> tuple[str, str | None]:
    name, _, preset = detector.partition(":")
    return name, preset or None


def _label(detector: str, labels: Mapping[str, str]) -> str:
    name, preset = _base(detector)
    label = labels.get(name, name)
    return f"{label} [{preset}]" if preset else label


def _table(
    agg: Mapping[str, Mapping[str, Mapping[str, Any]]],
    detectors: Sequence[str],
    tasks: Sequence[str],
    labels: Mapping[str, str],
) -> str:
    head = ["Method"] + [f"{TASK_LABELS.get(t, t)} {lab}" for t in tasks for lab, _ in METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]

    def pct(m: float) -> str:
        return f"{100 * m:.1f}"

    best: dict[tuple[str, str], str] = {}
    for t in tasks:
        for _, k in METRICS:
            means = [
                agg[t][d][k]["mean"]
                for d in detectors
                if d in agg.get(t, {}) and agg[t][d][k]["mean"] is not None
            ]
            if len(means) >= 2:  # bold marks a winner, so only where there is a comparison
                best[(t, k)] = pct(max(means))  # as shown: equal printed values tie
    for d in detectors:
        cells = [_label(d, labels)]
        for t in tasks:
            for _, k in METRICS:
                c = agg.get(t, {}).get(d)
                if c is None or c[k]["mean"] is None:
                    cells.append("–")
                    continue
                m, s = c[k]["mean"], c[k]["std"]
                txt = pct(m)
                if best.get((t, k)) == txt:
                    txt = f"**{txt}**"
                cells.append(txt if s is None else f"{txt} ± {100 * s:.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _seeds_line(agg: Mapping[str, Mapping[str, Mapping[str, Any]]], tasks: Sequence[str]) -> str:
    parts = []
    for t in tasks:
        n = sorted({len(c["seeds"]) for c in agg[t].values()})
        seeds = sorted({s for c in agg[t].values() for s in c["seeds"] if s is not None})
        parts.append(f"{TASK_LABELS.get(t, t)}: {'/'.join(map(str, n))} run(s), seeds {seeds}")
    return "; ".join(parts)


def ablation_sections(
    agg: Mapping[str, Mapping[str, Mapping[str, Any]]], alpha: float
) -> tuple[str, list[tuple[str, str]]]:
    """The caption line and the ``(heading, Markdown table)`` sections of ``ablation.md``.

    Args:
        agg: :func:`aggregate` of the runs (or the ``cells`` of ``ablation.json``).
        alpha: The runs' α (one for all, :func:`load_runs` checks it).
    """
    tasks = [t for t in TASK_ORDER if t in agg] + sorted(t for t in agg if t not in TASK_ORDER)
    present = sorted({d for t in tasks for d in agg[t]})

    def order(labels: Mapping[str, str], pool: Sequence[str]) -> list[str]:
        rank = {name: i for i, name in enumerate(labels)}
        return sorted(pool, key=lambda d: (rank.get(_base(d)[0], len(rank)), d))

    t3 = order(TABLE3_ROWS, [d for d in present if _base(d)[0] in TABLE3_ROWS])
    rest = order(OTHER_ROWS, [d for d in present if _base(d)[0] not in TABLE3_ROWS])
    caption = (
        f"Step-level metrics in percent, mean ± std over runs (α = {alpha}; "
        f"TPR, TNR, MCC at the conformal threshold). {_seeds_line(agg, tasks)}."
    )
    sections = (
        ("Spatio-temporal architecture ablation (paper Table 3)", t3, TABLE3_ROWS),
        ("Other GnnT variants and detectors (same columns)", rest, OTHER_ROWS),
    )
    return caption, [
        (heading, _table(agg, rows, tasks, labels)) for heading, rows, labels in sections if rows
    ]


def ablation_markdown(runs: Sequence[Mapping[str, Any]]) -> str:
    """The markdown of ``ablation.md`` (see the module docstring)."""
    caption, sections = ablation_sections(aggregate(runs), runs[0]["alpha"])
    md = ["# Ablation study", "", caption, ""]
    for heading, table in sections:
        md += [f"## {heading}", "", table, ""]
    return "\n".join(md)


def write_ablation(runs: Sequence[Mapping[str, Any]], out: Path) -> str:
    """Write ``out/ablation.md`` and ``out/ablation.json`` of ``runs``; return the markdown.

    Args:
        runs: The benchmark results of :func:`load_runs` (each with its ``_dir``).
        out: The output directory (created when missing).
    """
    out.mkdir(parents=True, exist_ok=True)
    md = ablation_markdown(runs)
    atomic_write_bytes(out / "ablation.md", md.encode())
    atomic_write_json(
        out / "ablation.json",
        {"alpha": runs[0]["alpha"], "runs": [r["_dir"] for r in runs], "cells": aggregate(runs)},
    )
    return md
