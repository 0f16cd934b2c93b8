"""``watchdog convert``: convert a dataset between the native, LeRobot and robomimic formats.

::

    watchdog convert --from lerobot --to native  BOTFAILS_DIR  data/botfails --task pick
    watchdog convert --to lerobot data/table_setting  out/table_setting_lerobot
    watchdog convert --from native --to robomimic data/table_setting/test.h5 out/test.hdf5

``--from`` defaults to ``auto`` (detected). Splits are kept (see ``docs/formats.md``).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from watchdog.core.errors import ConfigError
from watchdog.core.params import ArgumentParser


def build_parser() -> argparse.ArgumentParser:
    from watchdog.formats import FORMATS

    names = list(FORMATS)
    p = ArgumentParser(
        prog="watchdog convert",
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
    return p


def convert(
    src: str | Path,
    dst: str | Path,
    *,
    src_format: str | None = None,
    dst_format: str,
    task: str | None = None,
    overwrite: bool = False,
    videos: bool = True,
) -> dict[str, Any]:
    """Read every split of ``src`` and write them to ``dst``; return the summary.

    Raises:
        ConfigError: ``src`` and ``dst`` are the same path.
        DatasetError, UnknownNameError, NotAvailableError: bad input (one-line messages).
    """
    from watchdog.formats import detect_format, get_format, read_splits, write_dataset

    src, dst = Path(src), Path(dst)
    get_format(dst_format)
    if src.resolve() == dst.resolve():
        raise ConfigError(f"{dst}: DST must differ from SRC")
    found = detect_format(src)
    splits = read_splits(src, fmt=src_format, task=task)
    opts: dict[str, Any] = {"video_root": src if src.is_dir() else src.parent}
    if dst_format == "lerobot":
        opts["videos"] = videos
    summary = write_dataset(splits, dst, dst_format, overwrite=overwrite, **opts)
    return {"src": str(src), "from": found, "to": dst_format, **summary}


def main(a: argparse.Namespace | Sequence[str]) -> int:
    """Entry point of ``watchdog convert`` (``a.args``: the remaining argv strings)."""
    argv = list(a.args) if isinstance(a, argparse.Namespace) else list(a)
    if argv[:1] == ["--"]:  # ``watchdog convert -- --from ...``: argparse REMAINDER keeps it
        argv = argv[1:]
    ns = build_parser().parse_args(argv)
    summary = convert(
        ns.src,
        ns.dst,
        src_format=None if ns.src_format == "auto" else ns.src_format,
        dst_format=ns.dst_format,
        task=ns.task,
        overwrite=ns.overwrite,
        videos=ns.videos,
    )
    print(json.dumps(summary, indent=2))
    return 0
