"""Small mp4 helpers on OpenCV (imported lazily): probe, copy or cut a span, frame statistics."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np

from watchdog.core.errors import DatasetError, NotAvailableError
from watchdog.formats.tracks import VideoRef

_CODECS = {
    "fmp4": "mpeg4",
    "mp4v": "mpeg4",
    "avc1": "h264",
    "h264": "h264",
    "av01": "av1",
    "hev1": "hevc",
    "hvc1": "hevc",
    "vp09": "vp9",
}


def _cv2() -> Any:
    try:
        import cv2
    except ImportError:
        raise NotAvailableError(
            "copying videos needs OpenCV: pip install 'robot-watchdog[sim]' (or pass --no-videos)"
        ) from None
    return cv2


def probe(path: Path) -> dict[str, Any]:
    """``{"frames", "fps", "height", "width", "codec"}`` of an mp4."""
    cv2 = _cv2()
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise DatasetError(f"{path}: cannot open video")
        fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode("latin-1").lower()
        return {
            "frames": int(cap.get(cv2.CAP_PROP_FRAME_COUNT)),
            "fps": float(cap.get(cv2.CAP_PROP_FPS)),
            "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            "codec": _CODECS.get(fourcc.strip("\x00 "), fourcc.strip("\x00 ") or "unknown"),
        }
    finally:
        cap.release()


def is_whole_file(ref: VideoRef, info: dict[str, Any]) -> bool:
    if ref.from_timestamp > 1e-6:
        return False
    if ref.to_timestamp is None or info["fps"] <= 0:
        return True
    return abs(ref.to_timestamp - info["frames"] / info["fps"]) <= 1.0 / info["fps"]


def export(
    ref: VideoRef, dst: Path, n_frames: int, fps: float, size: tuple[int, int]
) -> dict[str, Any]:
    """Write the episode's video to ``dst`` and return ``{"frames", "fps", "height", "width",
    "codec"}`` of it.

    A whole file (``from_timestamp`` 0 and no end, or an end at the file's end) is copied as is;
    a span of a longer file (LeRobot v3 packs episodes) is cut to ``n_frames`` frames from
    ``from_timestamp`` and re-encoded (mpeg4). ``size`` (H, W) stands in when OpenCV cannot
    read a copied file.
    """
    if not ref.path.is_file():
        raise DatasetError(f"{ref.path}: missing video file")
    dst.parent.mkdir(parents=True, exist_ok=True)
    declared_whole = ref.from_timestamp <= 1e-6 and ref.to_timestamp is None
    try:
        info = probe(ref.path)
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
        return info
    cv2 = _cv2()
    start = round(ref.from_timestamp * (info["fps"] or fps))
    cap = cv2.VideoCapture(str(ref.path))
    out = cv2.VideoWriter(
        str(dst), cv2.VideoWriter_fourcc(*"mp4v"), fps, (info["width"], info["height"])
    )
    try:
        i = 0
        if start > 0 and cap.set(cv2.CAP_PROP_POS_FRAMES, start):
            i = round(cap.get(cv2.CAP_PROP_POS_FRAMES))
            if i != start:  # inexact seek: decode from the beginning instead
                cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                i = 0
        written = 0
        while written < n_frames:
            ok, frame = cap.read()
            if not ok:
                break
            if i >= start:
                out.write(frame)
                written += 1
            i += 1
    finally:
        cap.release()
        out.release()
    if written < n_frames:
        raise DatasetError(
            f"{ref.path}: video has {written} frames from {ref.from_timestamp:.3f} s, the episode "
            f"needs {n_frames}"
        )
    return probe(dst)


def frame_stats(path: Path, max_frames: int = 16) -> dict[str, np.ndarray]:
    """LeRobot image statistics of up to ``max_frames`` evenly spaced frames.

    Returns ``{"min", "max", "mean", "std"}`` each (3, 1, 1) in [0, 1] (RGB), and ``"count"`` (1,).
    """
    cv2 = _cv2()
    info = probe(path)
    n = max(info["frames"], 1)
    keep = set(np.linspace(0, n - 1, min(max_frames, n)).round().astype(int).tolist())
    cap = cv2.VideoCapture(str(path))
    frames: list[np.ndarray] = []
    try:
        i = 0
        while len(frames) < len(keep):
            ok, frame = cap.read()
            if not ok:
                break
            if i in keep:
                frames.append(frame[..., ::-1].astype(np.float64) / 255.0)
            i += 1
    finally:
        cap.release()
    if not frames:
        raise DatasetError(f"{path}: no decodable frames")
    x = np.stack(frames).reshape(-1, 3)
    shape = (3, 1, 1)
    return {
        "min": x.min(0).reshape(shape),
        "max": x.max(0).reshape(shape),
        "mean": x.mean(0).reshape(shape),
        "std": x.std(0).reshape(shape),
        "count": np.array([len(frames)]),
    }
