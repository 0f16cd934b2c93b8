"""Reading video frames for perception (OpenCV's FFmpeg backend, imageio-ffmpeg as fallback)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from watchdog.core.errors import DatasetError


def read_frames(
    path: str | os.PathLike[str], max_frames: int | None = None
) -> tuple[np.ndarray, float]:
    """Decode a video file.

    Args:
        path: Video file (mp4, ...).
        max_frames: Stop after this many frames (None: all).

    Returns:
        frames (T, H, W, 3) uint8 RGB and the container's frame rate (0.0 when unknown).

    Raises:
        DatasetError: the file is missing or no frame can be decoded.
    """
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: video file does not exist")
    frames: list[np.ndarray] = []
    fps = 0.0
    try:
        import cv2

        cap = cv2.VideoCapture(str(p))
        try:
            if cap.isOpened():
                fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
                while max_frames is None or len(frames) < max_frames:
                    ok, f = cap.read()
                    if not ok:
                        break
                    frames.append(np.ascontiguousarray(f[..., ::-1]))
        finally:
            cap.release()
    except ImportError:
        pass
    if not frames:
        try:
            import imageio_ffmpeg

            gen = imageio_ffmpeg.read_frames(str(p))
            meta = next(gen)
            w, h = meta["size"]
            fps = float(meta.get("fps") or 0.0)
            for buf in gen:
                frames.append(np.frombuffer(buf, np.uint8).reshape(h, w, 3).copy())
                if max_frames is not None and len(frames) >= max_frames:
                    break
            gen.close()
        except ImportError:
            pass
        except Exception as exc:
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise DatasetError(f"{p}: cannot read video ({first[:120]})") from None
    if not frames:
        raise DatasetError(f"{p}: cannot read video (no frame decoded)")
    shapes = {f.shape for f in frames}
    if len(shapes) != 1:
        raise DatasetError(f"{p}: frames change size mid-video {sorted(shapes)[:2]}")
    return np.stack(frames), fps
