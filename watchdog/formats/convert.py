"""Convert a dataset between the native, LeRobot and robomimic formats (``watchdog convert``).

Every split of the source is read and written to the destination format (see
``docs/formats.md``); the command line is :mod:`watchdog.cli.convert`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from watchdog.core.errors import ConfigError
from watchdog.formats import detect_format, get_format, read_splits, write_dataset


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
