"""LeRobot's video spans on :mod:`watchdog.io.video`: copy a whole file or cut a span, statistics.

LeRobot v3 packs several episodes into one mp4 and gives each its ``from_timestamp`` /
``to_timestamp``; the writer stores one file per episode, so a span is cut out (decoded with the
one reader, re-encoded with the one writer) and a whole file is copied as is.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.errors import DatasetError, NotAvailableError
from watchdog.formats.tracks import VideoRef
from watchdog.io.video import VideoInfo, probe, read_frames, read_frames_at, write_video


def is_whole_file(ref: VideoRef, info: VideoInfo) -> bool:
    """Whether ``ref`` spans all of its file (no start offset, no end or an end at the end)."""
    if ref.from_timestamp > 1e-6:
        return False
    if ref.to_timestamp is None or info.fps <= 0:
        return True
    return abs(ref.to_timestamp - info.frames / info.fps) <= 1.0 / info.fps


def export(
    ref: VideoRef, dst: Path, n_frames: int, fps: float, size: tuple[int, int]
) -> dict[str, Any]:
    """Write the episode's video to ``dst`` and return ``{"frames", "fps", "height", "width",
    "codec"}`` of it.

    A whole file (``from_timestamp`` 0 and no end, or an end at the file's end) is copied as is;
    a span of a longer file (LeRobot v3 packs episodes) is cut to ``n_frames`` frames from
    ``from_timestamp`` (frames decoded in order, exactly) and re-encoded as H.264
    (:func:`watchdog.io.video.write_video`). ``size`` (H, W) stands in when a declared-whole
    file cannot be read.
    """
    if not ref.path.is_file():
        raise DatasetError(f"{ref.path}: missing video file")
    dst.parent.mkdir(parents=True, exist_ok=True)
    declared_whole = ref.from_timestamp <= 1e-6 and ref.to_timestamp is None
    try:
        info = probe(ref.path)
    except NotAvailableError:
        raise NotAvailableError(
            "copying videos needs OpenCV: pip install 'robot-watchdog[sim]' (or pass --no-videos)"
        ) from None
    except DatasetError:
        if not declared_whole:
            raise
        shutil.copyfile(ref.path, dst)
        return {
            "frames": n_frames,
            "fps": fps,
            "height": size[0],
            "width": size[1],
            "codec": "unknown",
        }
    if is_whole_file(ref, info):
        shutil.copyfile(ref.path, dst)
        return info.as_dict()
    start = round(ref.from_timestamp * (info.fps or fps))
    frames = read_frames(ref.path, start, start + n_frames)
    if len(frames) < n_frames:
        raise DatasetError(
            f"{ref.path}: video has {len(frames)} frames from {ref.from_timestamp:.3f} s, the "
            f"episode needs {n_frames}"
        )
    write_video(dst, frames, fps)
    return probe(dst).as_dict()


def frame_stats(path: Path, max_frames: int = 16) -> dict[str, np.ndarray]:
    """LeRobot image statistics of up to ``max_frames`` evenly spaced frames.

    Returns ``{"min", "max", "mean", "std"}`` each (3, 1, 1) in [0, 1] (RGB), and ``"count"`` (1,).
    """
    n = max(probe(path).frames, 1)
    keep = np.linspace(0, n - 1, min(max_frames, n)).round().astype(int)
    frames = read_frames_at(path, keep.tolist())
    if len(frames) == 0:
        raise DatasetError(f"{path}: no decodable frames")
    x = (frames.astype(np.float64) / 255.0).reshape(-1, 3)
    shape = (3, 1, 1)
    return {
        "min": x.min(0).reshape(shape),
        "max": x.max(0).reshape(shape),
        "mean": x.mean(0).reshape(shape),
        "std": x.std(0).reshape(shape),
        "count": np.array([len(frames)]),
    }
