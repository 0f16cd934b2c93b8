"""``watchdog ablation RUN... --out DIR``: pool benchmark runs into the paper's Table 3.

The tables are :mod:`watchdog.evaluation.ablation`'s; this module is the command line.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from watchdog.cli._args import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser(
        "ablation",
        help="pool benchmark runs over seeds into the paper's Table 3",
        description="Pool benchmark runs (one per seed and task) into the paper's Table 3.",
    )
    p.add_argument("runs", nargs="+", help="benchmark output directories (with results.json)")
    p.add_argument("--out", required=True, help="directory for ablation.md and ablation.json")
    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from watchdog.evaluation.ablation import load_runs, write_ablation

    print(write_ablation(load_runs(a.runs), Path(a.out)))
    return 0
