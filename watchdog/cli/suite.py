"""``watchdog suite``: list, run (with the regression gate), report, digests.

::

    watchdog suite list
    watchdog suite run NAME --out DIR [--baseline OLD/results.json] [--detectors a,b:preset]
    watchdog suite report RESULTS --out DIR
    watchdog suite digests NAME --out DIR      # (re)write NAME.digests.json beside the suite

``run`` exits 3 (as ``watchdog benchmark``'s floors) when the gate finds a regression, with one
line per regression on stderr, ``watchdog: regression: <detector> on <task> <group>: <metric>
<old> -> <new> (change, paired 95% interval [lo, hi], B, seed)``.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from watchdog.cli._args import Subparsers
from watchdog.core.params import positive_int

EXIT_REGRESSION = 3


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser(
        "suite",
        help="versioned benchmark suites: run, regression gate, leaderboard",
        description="Versioned benchmark suites.",
    )
    verbs = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    ls = verbs.add_parser("list", help="the shipped suites")
    ls.set_defaults(func=run, step=_list)
    r = verbs.add_parser("run", help="run a suite (and gate it against a baseline)")
    r.add_argument("suite", help="a shipped suite name (see 'list') or a suite .json path")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument("--baseline", help="results.json (or its directory) of an earlier run")
    r.add_argument("--detectors", help="comma-separated subset or replacement of the suite's")
    r.add_argument("--workers", type=positive_int, default=1, help="generation workers")
    r.set_defaults(func=run, step=_run)
    rep = verbs.add_parser("report", help="Markdown and HTML leaderboard of a run")
    rep.add_argument("results", help="results.json of a run, or its directory")
    rep.add_argument("--out", required=True, help="directory for leaderboard.md and .html")
    rep.set_defaults(func=run, step=_report)
    d = verbs.add_parser("digests", help="generate a suite's data and rewrite its digests file")
    d.add_argument("suite")
    d.add_argument("--out", required=True, help="where the data is generated")
    d.add_argument("--workers", type=positive_int, default=1)
    d.set_defaults(func=run, step=_digests)


def run(args: argparse.Namespace) -> int:
    """Run the suite verb's step (list, run, report, digests)."""
    return int(args.step(args))


def _list(args: argparse.Namespace) -> int:
    from watchdog.evaluation.suite.definition import list_suites

    for s in list_suites():
        dets = ", ".join(s.detectors)
        print(f"{s.name}: {s.description}")
        print(
            f"  alpha {s.alpha}, band {s.band}, persist {s.persist}, bootstrap B={s.bootstrap.B} "
            f"seed {s.bootstrap.seed}; detectors: {dets}"
        )
        for t in s.tasks:
            print(
                f"  {t.task} ({t.embodiment}): seed {t.seed}, train {t.train}, calib {t.calib}, "
                f"test {t.test_per_mode} per mode"
            )
    return 0


def _run(args: argparse.Namespace) -> int:
    from failure_injectors.generate import generate_dataset  # MuJoCo: only when generating
    from watchdog.evaluation.suite.definition import load_suite
    from watchdog.evaluation.suite.gate import gate
    from watchdog.evaluation.suite.leaderboard import summary_table, write_leaderboard
    from watchdog.evaluation.suite.results import load_results
    from watchdog.evaluation.suite.run import run_suite

    suite = load_suite(args.suite)
    old = load_results(args.baseline) if args.baseline else None  # a bad path fails first
    dets = None
    if args.detectors:
        dets = [d.strip() for d in args.detectors.split(",") if d.strip()]
    cmd = (
        "watchdog suite " + shlex.join(a for a in sys.argv[2:])
        if sys.argv[1:2] == ["suite"]
        else None
    )
    run_suite(
        suite,
        Path(args.out),
        dets,
        workers=args.workers,
        progress=sys.stderr.isatty(),
        command=cmd,
        generate=generate_dataset,
    )
    new = load_results(Path(args.out))
    md, _ = write_leaderboard(new, Path(args.out))
    print(summary_table(new))
    print(f"leaderboard: {md}")
    if old is None:
        return 0
    bad = gate(old, new)
    for c in bad:
        print(f"watchdog: regression: {c.message()}", file=sys.stderr)
    if bad:
        return EXIT_REGRESSION
    print(f"gate: passed against {old.path}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from watchdog.evaluation.suite.leaderboard import write_leaderboard
    from watchdog.evaluation.suite.results import load_results

    md, html = write_leaderboard(load_results(args.results), Path(args.out))
    print(f"leaderboard: {md} {html}")
    return 0


def _digests(args: argparse.Namespace) -> int:
    from failure_injectors.generate import generate_dataset  # MuJoCo: only when generating
    from watchdog.evaluation.suite.definition import load_suite
    from watchdog.evaluation.suite.run import write_digests

    f = write_digests(
        load_suite(args.suite),
        Path(args.out),
        workers=args.workers,
        progress=True,
        generate=generate_dataset,
    )
    print(f"digests: {f}")
    return 0
