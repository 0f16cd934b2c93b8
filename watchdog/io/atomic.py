"""The one atomic writer: build an output beside its final name, then rename it into place.

Every file or directory the package writes (datasets, models, videos, JSON, reports) goes
through :func:`atomic_path`, so an interrupted run never leaves a half-written file under a final
name, and a reader never sees one. The rename is atomic on POSIX when the temporary path is on
the same file system, which is why the temporary name is a hidden sibling of the target::

    with atomic_path(out / "train.h5") as tmp:   # tmp = out/.train.tmp-<pid>.h5
        write(tmp)                               # renamed to out/train.h5 only on success

The temporary name keeps the target's suffix, since some writers choose the container from it
(ffmpeg: ``.mp4``).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from watchdog.core.errors import DatasetError

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_json", "read_json"]


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        p.unlink(missing_ok=True)


def _fsync(p: Path) -> None:
    """Flush a finished file to disk before the rename makes it visible (no-op for dirs)."""
    if p.is_file():
        with open(p, "rb+") as fh:
            os.fsync(fh.fileno())


@contextlib.contextmanager
def atomic_path(
    dst: str | os.PathLike[str], *, directory: bool = False, overwrite: bool = True
) -> Iterator[Path]:
    """Yield a temporary path beside ``dst``; on success rename it to ``dst``.

    Args:
        dst: The final file or directory.
        directory: Create the temporary path as an empty directory (else the caller creates a
            file there).
        overwrite: Replace an existing ``dst`` (by two renames: old aside, new in, old
            removed); if False an existing ``dst`` is refused before anything is written.

    Raises:
        DatasetError: ``dst`` exists and ``overwrite`` is False, or ``dst`` is a directory
            where a file is to be written.

    On an exception inside the block the temporary path is removed and ``dst`` is untouched.
    """
    dst = Path(dst)
    if dst.exists() and not overwrite:
        raise DatasetError(f"{dst}: already exists; pass --overwrite to replace it")
    if not directory and dst.is_dir():
        raise DatasetError(f"{dst}: is a directory, expected a file path to write")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.stem}.tmp-{os.getpid()}{dst.suffix}")
    _remove(tmp)
    if directory:
        tmp.mkdir()
    try:
        yield tmp
        _fsync(tmp)
        if dst.exists():
            old = dst.with_name(f".{dst.name}.old-{os.getpid()}")
            _remove(old)
            os.replace(dst, old)
            os.replace(tmp, dst)
            _remove(old)
        else:
            os.replace(tmp, dst)
    finally:
        if tmp.exists() or tmp.is_symlink():
            _remove(tmp)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON (one trailing newline), atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def read_json(path: str | os.PathLike[str]) -> Any:
    """Parse a JSON file; a truncated or malformed one raises a one-line DatasetError."""
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: invalid JSON ({exc.msg} at line {exc.lineno})") from None
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: not a JSON text file (not UTF-8)") from None
