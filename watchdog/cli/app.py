"""The ``watchdog`` command line: one argparse tree, one module per verb.

Each verb is a module of this package with ``add_parser(subparsers)`` (its arguments and help,
``set_defaults(func=run)``) and ``run(args) -> int``; ``suite`` and ``policy`` hold a nested
tree of their own verbs. A verb module imports the heavy parts (MuJoCo, torch, the evaluation)
inside ``run``, so building the whole tree stays cheap.

Every command has ``--help``. Bad input exits non-zero with one line and never a traceback:
a bad argument (unknown flag, missing or ill-typed value) prints
``watchdog CMD: error: ... (see 'watchdog CMD --help')`` and exits 2 (the
:class:`~watchdog.core.params.ArgumentParser` of every parser in the tree); bad data,
parameters or model files print ``watchdog: error: ...`` naming the input and exit 1. Only a bug
(an exception that is not a :class:`~watchdog.core.errors.WatchdogError` or an OS error)
tracebacks.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from watchdog.cli import (
    ablation,
    benchmark,
    calibrate,
    convert,
    evaluate,
    fit,
    generate,
    info,
    monitor,
    policy,
    report,
    suite,
    track,
)
from watchdog.cli._args import parse_tree
from watchdog.core.errors import WatchdogError
from watchdog.core.params import ArgumentParser

EXIT_ERROR = 1

#: The verbs, in the order ``watchdog --help`` lists them.
VERBS = (
    generate,
    info,
    fit,
    calibrate,
    evaluate,
    benchmark,
    report,
    ablation,
    track,
    monitor,
    convert,
    suite,
    policy,
)

# Two habits of the verbs that parsed their own argv before the tree existed, kept: a "--" right
# after convert or track is ignored (``watchdog convert -- --from lerobot SRC DST``; argparse
# alone would make every later token a positional), and a token no parser can place is
# reported by the verb's parser, ``watchdog suite: error: unrecognized arguments: ...``.
_SEPARATOR_IGNORED = ("convert", "track")
_OWN_ERRORS = ("report", "ablation", "track", "monitor", "convert", "suite", "policy")


def build_parser() -> argparse.ArgumentParser:
    """The whole tree: the root, one subparser per verb (and the verbs of suite and policy)."""
    p = ArgumentParser(  # its subparsers share the class: one-line argument errors
        prog="watchdog", description="Object-centric failure detection for robot manipulation."
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for verb in VERBS:
        verb.add_parser(sub)
    return p


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """The namespace of ``argv``; its ``func`` runs the verb.

    A bad command line prints one line and raises SystemExit(2), as argparse does.
    """
    argv = list(argv)
    if argv[:1] and argv[0] in _SEPARATOR_IGNORED and argv[1:2] == ["--"]:
        del argv[1]
    return parse_tree(build_parser(), argv, _OWN_ERRORS)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; return its exit status (errors print one line on stderr)."""
    a = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return int(a.func(a))
    except (WatchdogError, OSError) as exc:
        print(f"watchdog: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("watchdog: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
