"""GnnT ablation (issue #17 item 3, docs/sensitivity.md section 5): one config override per row.

Each row fits ``make_detector("gnnt", preset=PRESET, config=OVERRIDE)`` on the dataset's train
split (model seed 0, one torch thread), scores the calib and test splits, calibrates the
paper's flat threshold (α = 0.1, band ``max``, k = 1, as ``watchdog benchmark --alpha 0.1
--bands max --persist 1``), and writes ``OUT/scores/ROW.npz`` (the benchmark's score-file
layout), ``OUT/ROW.json`` (override, resolved config, epochs run, seconds) and
``OUT/models/ROW``. Rows already in ``OUT`` are not refitted (the runs resume), and the table is
printed by ``scripts/sensitivity_table.py``'s ``table`` (per-mode step AUPR, FAR).

A row whose override differs from an already fitted row's only in score-time fields
(:data:`SCORE_ONLY`, read by ``prediction_scores`` and never by training) rescores that row's
model instead of refitting it: with the same seed the refit would give the same weights bit
for bit (CPU determinism, watchdog/detectors/torch_detector.py), so only the score changes.

Usage::

    python scripts/gnnt_ablation.py --data D --out R                 # the default rows
    python scripts/gnnt_ablation.py --data D --out R --rows cpu,window-40 \
        --row 'scene+window-40={"frame": "scene", "window": 40}'
    python scripts/gnnt_ablation.py --out R --table-only             # print the table
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import sensitivity_table  # (the table's one implementation, next to this script)

from watchdog.detectors.registry import load_detector, make_detector
from watchdog.evaluation.pipeline import calibrate, score_all, write_scores
from watchdog.formats import load_episodes

ALPHA = 0.1

#: The rows of docs/sensitivity.md section 5, by name: config overrides of the preset.
ROWS: dict[str, dict[str, Any]] = {
    "cpu": {},
    "horizon-30": {"horizon": 30},
    "scene": {"frame": "scene"},
    "no-progress-pe": {"pos_enc": ["time", "entity"]},
    "window-40": {"window": 40},
    "edge-weight-0": {"score_edge_weight": 0.0},
    "epochs-80": {"epochs": 80},
    "scene+epochs-80": {"frame": "scene", "epochs": 80},  # the best two rows together
}
DEFAULT_ROWS = ("cpu", "edge-weight-0", "window-40", "epochs-80")

#: Config fields read only when scoring (GnnT's ``prediction_scores`` / ``_reduce``).
SCORE_ONLY = frozenset({"score_edge_weight", "score_reduce"})


def parse_rows(names: str, extra: list[str]) -> dict[str, dict[str, Any]]:
    """Named rows from ``--rows`` (keys of :data:`ROWS`) plus ``NAME=JSON`` rows of ``--row``."""
    rows = {}
    for n in filter(None, names.split(",")):
        if n not in ROWS:
            sys.exit(f"--rows: unknown row {n!r}; known: {', '.join(ROWS)}")
        rows[n] = ROWS[n]
    for spec in extra:
        name, sep, js = spec.partition("=")
        try:
            override = json.loads(js) if sep else None
        except json.JSONDecodeError as exc:
            sys.exit(f"--row {name!r}: the override is not JSON ({exc})")
        if not isinstance(override, dict):
            sys.exit(f"--row {spec!r}: expected NAME={{...}}, a JSON object of config fields")
        rows[name] = override
    return rows


def _parent(override: dict[str, Any], out: Path) -> str | None:
    """A fitted row of ``out`` whose override equals this one up to score-only fields."""
    train_part = {k: v for k, v in override.items() if k not in SCORE_ONLY}
    if train_part == override:
        return None
    for log in sorted(out.glob("*.json")):
        rec = json.loads(log.read_text())
        if rec.get("rescored_from") is None and rec["override"] == train_part:
            return rec["row"]
    return None


def run_row(name: str, override: dict[str, Any], preset: str, data: Path, out: Path) -> None:
    """Fit (or rescore) one row, calibrate it, and write its score file, log and model."""
    train, calib, test = (load_episodes(data, s) for s in ("train", "calib", "test"))
    parent = _parent(override, out)
    t0 = time.perf_counter()
    if parent is not None:  # score-time override: the parent's weights, this row's score
        det = load_detector(out / "models" / parent)
        cfg = det.model_.cfg
        det.model_.cfg = dataclasses.replace(
            cfg, **{k: override[k] for k in SCORE_ONLY & override.keys()}
        )
    else:
        det = make_detector("gnnt", preset=preset, config=override or None, progress=False)
        det.fit(train)
        det.save(out / "models" / name)
    fit_s = time.perf_counter() - t0
    s_cal = score_all(det, calib)
    s_test = score_all(det, test)
    cal = calibrate(det, calib, ALPHA, band="max", persist=1, scores=s_cal)
    alarms = [cal.statistic(s, ep.fps) > cal.threshold_ for ep, s in zip(test, s_test, strict=True)]
    (out / "scores").mkdir(parents=True, exist_ok=True)
    write_scores(out / "scores" / f"{name}.npz", test, s_test, cal.threshold_, alarms)
    rec = {
        "row": name,
        "preset": preset,
        "override": override,
        "rescored_from": parent,
        "data": str(data),
        "config": dataclasses.asdict(det.model_.cfg),
        "epochs_run": len(det.history_),
        "fit_seconds": fit_s,
        "threshold": float(cal.threshold_),
    }
    tmp = out / f".{name}.json.tmp"
    tmp.write_text(json.dumps(rec, indent=1, default=str))
    tmp.replace(out / f"{name}.json")  # atomic: a row counts as done once its log exists
    print(f"[{name}] done: {rec['epochs_run']} epochs, {fit_s:.0f} s", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="dataset directory (train/calib/test .h5)")
    ap.add_argument("--out", type=Path, required=True, help="run directory (resumable)")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--rows", default=",".join(DEFAULT_ROWS), help="names of ROWS, comma-separated")
    ap.add_argument("--row", action="append", default=[], help="extra row NAME=JSON override")
    ap.add_argument("--table-only", action="store_true", help="print the table of OUT and exit")
    args = ap.parse_args()
    torch.set_num_threads(1)  # a shared machine; also what the docs' timings assume
    if not args.table_only:
        if args.data is None:
            sys.exit("--data is required unless --table-only")
        args.out.mkdir(parents=True, exist_ok=True)
        for name, override in parse_rows(args.rows, args.row).items():
            if (args.out / f"{name}.json").is_file():
                print(f"[{name}] already in {args.out}, kept", flush=True)
                continue
            run_row(name, override, args.preset, args.data, args.out)
    logs = sorted(args.out.glob("*.json"), key=lambda p: p.stat().st_mtime)  # run order
    names = [p.stem for p in logs]
    sensitivity_table.table([str(args.out / "scores" / f"{n}.npz") for n in names])


if __name__ == "__main__":
    main()
