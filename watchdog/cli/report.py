"""``watchdog report --results DIR``: one static HTML page of a benchmark or ablation output.

The page is :func:`watchdog.evaluation.report.build_report`'s; this module is the command line.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from watchdog.cli._args import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser(
        "report",
        help="static HTML report of a benchmark",
        description="Build a static HTML report of a benchmark.",
    )
    p.add_argument("--results", required=True, help="benchmark output directory")
    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from watchdog.evaluation.report import build_report

    print(f"report: {build_report(Path(a.results))}")
    return 0
