"""``watchdog convert``: convert a dataset between the native, LeRobot and robomimic formats.

::

    watchdog convert --from lerobot --to native  BOTFAILS_DIR  data/botfails --task pick
    watchdog convert --to lerobot data/table_setting  out/table_setting_lerobot
    watchdog convert --from native --to robomimic data/table_setting/test.h5 out/test.hdf5

``--from`` defaults to ``auto`` (detected). Splits are kept (see ``docs/formats.md``). The
conversion is :func:`watchdog.formats.convert.convert`; this module is the command line.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence

from watchdog.cli._args import Subparsers, parse_tree
from watchdog.core.params import ArgumentParser


def add_parser(sub: Subparsers) -> None:
    from watchdog.formats import FORMATS

    names = list(FORMATS)
    p = sub.add_parser(
        "convert",
        help="convert between dataset formats (native, lerobot, robomimic)",
        description="Convert a dataset between formats: "
        + "; ".join(f"{f.name}: {f.description}" for f in FORMATS.values()),
    )
    p.add_argument(
        "--from",
        dest="src_format",
        default="auto",
        choices=["auto", *names],
        help="format of SRC (default: detected)",
    )
    p.add_argument(
        "--to",
        dest="dst_format",
        required=True,
        choices=names,
        help="format to write (lerobot writes v3.0)",
    )
    p.add_argument(
        "--task",
        default=None,
        help="keep only this task (required for a BotFails root with several tasks)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing DST")
    p.add_argument(
        "--no-videos",
        dest="videos",
        action="store_false",
        help="lerobot output: leave the episodes' videos out",
    )
    p.add_argument("src", metavar="SRC", help="dataset directory or file to read")
    p.add_argument("dst", metavar="DST", help="directory (native, lerobot) or file (robomimic)")
    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from watchdog.formats.convert import convert

    summary = convert(
        a.src,
        a.dst,
        src_format=None if a.src_format == "auto" else a.src_format,
        dst_format=a.dst_format,
        task=a.task,
        overwrite=a.overwrite,
        videos=a.videos,
    )
    print(json.dumps(summary, indent=2))
    return 0


def main(argv: Sequence[str]) -> int:
    """``watchdog convert ARGV`` for Python callers: errors raise instead of printing one line.

    A bad command line raises SystemExit(2) after its one line, as argparse does.
    """
    root = ArgumentParser(prog="watchdog")
    add_parser(root.add_subparsers(dest="command", required=True))
    return run(parse_tree(root, ["convert", *argv], ("convert",)))
