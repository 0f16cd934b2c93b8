"""What the verb modules share: the subparsers type and the argument types of several verbs.

The converters are built on :mod:`watchdog.core.params`'s (the one validation mechanism): a bad
value is refused by argparse in one line, ``watchdog VERB: error: argument --X: ...``.
"""

from __future__ import annotations

import argparse
from collections.abc import Collection, Sequence

from watchdog.core.params import positive_int

#: What ``watchdog.cli.app`` hands each verb's ``add_parser``.
Subparsers = argparse._SubParsersAction


def folds(text: str) -> int:
    """``--folds K``: an integer >= 2 (K out-of-fold refits need two folds at least)."""
    v = positive_int(text)
    if v < 2:
        raise argparse.ArgumentTypeError(f"expected an integer >= 2, got {text!r}")
    return int(v)


def csv_list(s: str) -> list[str]:
    """The non-empty, stripped items of a comma-separated value."""
    return [x.strip() for x in s.split(",") if x.strip()]


def parse_tree(
    root: argparse.ArgumentParser, argv: Sequence[str], own_errors: Collection[str] = ()
) -> argparse.Namespace:
    """``root.parse_args(argv)``, but tokens no parser could place are reported by the verb's
    parser (``watchdog VERB: error: unrecognized arguments: ...``) for the verbs in
    ``own_errors``; by the root's for the others.

    A bad command line prints one line and raises SystemExit(2), as argparse does.
    """
    ns, extras = root.parse_known_args(argv)
    if extras:
        where = root
        if ns.command in own_errors:
            verbs = next(a for a in root._actions if isinstance(a, argparse._SubParsersAction))
            where = verbs.choices[ns.command]
        where.error(f"unrecognized arguments: {' '.join(extras)}")
    return ns
