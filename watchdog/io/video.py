"""The one video reader and the one video writer.

Reading: OpenCV's bundled FFmpeg (``cv2.VideoCapture``), frames decoded in order, exactly
(no seeking: a frame-index seek is inexact for some codecs). Writing: H.264 mp4 by the ffmpeg
binary that the ``imageio-ffmpeg`` wheel ships, fed raw RGB through a pipe
(``imageio_ffmpeg.write_frames``), atomically (:func:`watchdog.io.atomic.atomic_path`).

Why these two (``scripts/bench_video.py``, measured 2026-12-15 on the 2-core CPU machine over the
14 videos of three small generated datasets, 256² H.264, 243-442 frames, median of 5 repeats,
each library at its default decoder threads; OpenCV 5.1.0, imageio-ffmpeg 0.8.2 / ffmpeg n9.0.2,
PyAV 18.1.1; the machine was shared, so fps move by ~±30 % between runs)::

    backend          decode fps  decoded = reported = written  pixels vs OpenCV
    opencv               5045          14/14                    (reference)
    imageio-ffmpeg       2373          14/14                    identical
    pyav                 4605          14/14                    identical

All three decode the same pixels and exact counts on our files (and on mpeg4, MJPG and odd-sized
yuv444p H.264 files), so the choice rests on speed and on what else each brings: OpenCV and
PyAV tie (within noise, single-threaded too), imageio-ffmpeg is half as fast (every frame
crosses a pipe). OpenCV needs no new dependency (both extras that read video, ``sim`` and
``perception``, already require it), its ``grab()`` skips a frame's colour conversion (FIDeL
reads every k-th frame), and every reader the project had was OpenCV's, so FIDeL features,
tracker outputs and scores are unchanged by construction. Encoding cannot use OpenCV (its
bundled FFmpeg has no libx264 and no rate control) or PyAV (its own libx264 build would change
every file's bytes): the ffmpeg binary of imageio-ffmpeg is what wrote every mp4 so far
(through mediapy, which only wrapped the same pipe), and :class:`VideoWriter` passes it the same
options, so the files are byte-identical to those mediapy wrote (checked on generated datasets
and in ``tests/test_video_io.py``). The binary is always imageio-ffmpeg's, never an ``ffmpeg``
on PATH, so the bytes do not depend on what a machine has installed.

Errors are one line naming the file: missing (``video file does not exist``), not openable
(``cannot read video``: garbage, empty, or an mp4 cut before its index), no frame, or fewer
frames decoding than the container lists (``video is truncated``).

Shapes::

    frames (T, H, W, 3) uint8 RGB; one frame (H, W, 3) uint8 RGB
"""

from __future__ import annotations

import dataclasses
import math
import os
import queue
import threading
from collections.abc import Callable, Iterable
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from watchdog.core.errors import ConfigError, DatasetError, NotAvailableError
from watchdog.io.atomic import atomic_path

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


@dataclasses.dataclass(frozen=True)
class VideoInfo:
    """What the container says about a video's stream.

    Attributes:
        frames: Frame count from the container's index (:func:`read_frames` checks that a whole
            read decodes exactly this many; 0 where the container gives none).
        fps: Frame rate (0.0 where unknown).
        height, width: Frame size in pixels.
        codec: ``"h264"``, ``"mpeg4"``, ``"av1"``, ... (from the stream's FourCC).
    """

    frames: int
    fps: float
    height: int
    width: int
    codec: str

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _cv2() -> Any:
    try:
        import cv2
    except ImportError:
        raise NotAvailableError(
            "reading video needs OpenCV: pip install 'robot-watchdog[sim]'"
        ) from None
    return cv2


def _open(path: str | os.PathLike[str]) -> tuple[Any, Path]:
    """An opened ``cv2.VideoCapture`` of ``path``, or a one-line :class:`DatasetError`."""
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: video file does not exist")
    cap = _cv2().VideoCapture(str(p))
    if not cap.isOpened():
        cap.release()
        raise DatasetError(f"{p}: cannot read video (not a video file, or truncated)")
    return cap, p


def probe(path: str | os.PathLike[str]) -> VideoInfo:
    """Frame count, rate, size and codec of a video, from its container (nothing decoded)."""
    cv2 = _cv2()
    cap, _ = _open(path)
    try:
        fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode("latin-1")
        fourcc = fourcc.lower().strip("\x00 ")
        return VideoInfo(
            frames=max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0),
            fps=float(cap.get(cv2.CAP_PROP_FPS) or 0.0),
            height=int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            width=int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            codec=_CODECS.get(fourcc, fourcc or "unknown"),
        )
    finally:
        cap.release()


def count_frames(path: str | os.PathLike[str]) -> int:
    """The number of frames of a video: the container's count (which :func:`read_frames` checks
    a whole read against), or, where the container gives none, the frames that decode."""
    listed = probe(path).frames
    if listed > 0:
        return listed
    return _decode(path, lambda t: False, math.inf)[1]


def _decode(
    path: str | os.PathLike[str], keep: Callable[[int], bool], stop: float
) -> tuple[list[np.ndarray], int, Path]:
    """Decode frames ``t < stop`` in order, converting those with ``keep(t)`` to RGB.

    Returns the kept frames, the number of frames decoded (``t`` reached) and the path. Frames
    not kept are only ``grab()``-ed (decoded, not converted). Raises :class:`DatasetError` when
    the container's index lists more frames than decode before ``stop`` (a truncated file).
    """
    cv2 = _cv2()
    cap, p = _open(path)
    frames: list[np.ndarray] = []
    t = 0
    try:
        listed = max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
        while t < stop:
            if keep(t):
                ok, bgr = cap.read()
                if not ok:
                    break
                frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            elif not cap.grab():
                break
            t += 1
    finally:
        cap.release()
    if t == 0 and stop > 0:
        raise DatasetError(f"{p}: cannot read video (no frame decoded)")
    if t < min(listed, stop):
        raise DatasetError(f"{p}: video is truncated: {t} of its {listed} frames decode")
    if len({f.shape for f in frames}) > 1:
        raise DatasetError(
            f"{p}: frames change size mid-video {sorted({f.shape for f in frames})[:2]}"
        )
    return frames, t, p


def read_frames(
    path: str | os.PathLike[str], start: int = 0, stop: int | None = None, step: int = 1
) -> np.ndarray:
    """Frames ``start, start + step, ... < stop`` of a video (``stop`` None: to the end).

    Like a slice: a ``stop`` past the end gives the frames there are. Every frame before ``stop``
    is decoded in order (frames outside the selection only ``grab()``-ed), and fewer decoding
    than the container's index lists is a truncated file, not a short video.

    Returns:
        (T, H, W, 3) uint8 RGB; T is 0 when ``start`` is past the end or ``stop == start``.

    Raises:
        DatasetError: the file is missing, not a readable video, truncated, or no frame decodes.
        ConfigError: negative ``start``, ``stop < start`` or ``step < 1``.
    """
    if start < 0 or step < 1 or (stop is not None and stop < start):
        raise ConfigError(
            f"read_frames: need 0 <= start <= stop, step >= 1 ({start}, {stop}, {step})"
        )
    frames, _, p = _decode(
        path, lambda t: t >= start and (t - start) % step == 0, math.inf if stop is None else stop
    )
    if not frames:  # start past the end: an empty array of the video's frame size
        info = probe(p)
        return np.zeros((0, info.height, info.width, 3), np.uint8)
    return np.stack(frames)


def read_frames_at(path: str | os.PathLike[str], indices: Iterable[int]) -> np.ndarray:
    """The frames at ``indices`` (sorted, duplicates dropped), decoded in one pass.

    Returns:
        (K, H, W, 3) uint8 RGB, K <= the number of distinct indices (those past the end are
        left out).
    """
    want = sorted({int(i) for i in indices})
    if not want or want[0] < 0:
        raise ConfigError(f"read_frames_at: need non-negative frame indices, got {want[:3]}")
    wanted = set(want)
    frames, _, p = _decode(path, wanted.__contains__, want[-1] + 1)
    if not frames:
        info = probe(p)
        return np.zeros((0, info.height, info.width, 3), np.uint8)
    return np.stack(frames)


def read_frame(path: str | os.PathLike[str], t: int) -> np.ndarray:
    """Frame ``t`` of a video as (H, W, 3) uint8 RGB (decoded sequentially, exact)."""
    frames, _, p = _decode(path, lambda i: i == t, t + 1)
    if not frames:
        raise DatasetError(f"{p}: video has fewer than {t + 1} frames")
    return frames[0]


def _ffmpeg() -> Any:
    try:
        import imageio_ffmpeg
    except ImportError:
        raise NotAvailableError(
            "writing video needs the imageio-ffmpeg package (extra 'sim')"
        ) from None
    return imageio_ffmpeg


_STOP = object()  # tells the encoder thread that no frame follows


class VideoWriter:
    """Streaming H.264 mp4 writer: raw RGB frames piped into ffmpeg, the file renamed into place.

    Rate control: ``crf`` (with ``-vb 0``) when given, else a constant quantiser ``-qp`` 20 up to
    640×480 and 28 above (mediapy's default, kept so existing files keep their bytes). Pixel
    format yuv420p when both sides are even, else yuv444p. ``preset`` / ``threads`` are passed to
    x264 as ``-preset`` / ``-threads`` when given.

    Frames go to ffmpeg from a thread of this writer (``queue_size`` > 0): :meth:`write` copies
    the frame into a bounded queue and returns, so the caller (a renderer) is not held up while
    the pipe waits for ffmpeg to take a frame; at most ``queue_size`` frames wait (the caller
    blocks beyond that). ffmpeg receives the same frames in the same order with the same
    options as when they are piped inline (``queue_size=0``), so the file's bytes are the same.
    A failure of ffmpeg while writing is raised by the next :meth:`write` or by :meth:`close`,
    as one line.

    Use as a context manager (or :meth:`open` / :meth:`close`): ``close`` finishes the file and
    renames it to ``path``; leaving the ``with`` block by an exception removes the partial file.

    Args:
        path: The mp4 to write (its parent is created).
        shape: (H, W) of every frame.
        fps: Frame rate.
        crf: x264 constant rate factor, or None for the constant quantiser above.
        preset: x264 preset (e.g. ``"ultrafast"``), or None for x264's default.
        threads: Encoder threads, or None for ffmpeg's default.
        queue_size: Frames that may wait for the encoder thread; 0 pipes each frame to ffmpeg
            in the calling thread.

    Attributes:
        frames_written: Frames accepted so far.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        shape: tuple[int, int],
        fps: float,
        *,
        crf: float | None = None,
        preset: str | None = None,
        threads: int | None = None,
        queue_size: int = 8,
    ) -> None:
        self.path = Path(path)
        self.shape = (int(shape[0]), int(shape[1]))
        self.fps = fps
        self.crf = crf
        self.preset = preset
        self.threads = threads
        self.queue_size = queue_size
        self._atomic: Any = None
        self._tmp: Path | None = None
        self._gen: Any = None
        self._queue: queue.Queue[Any] | None = None
        self._pump: threading.Thread | None = None
        self._error: BaseException | None = None  # set by the encoder thread
        self.frames_written = 0

    def _output_params(self) -> list[str]:
        H, W = self.shape
        if self.crf is not None:
            rate = ["-vb", "0", "-crf", f"{self.crf}"]
        else:
            rate = ["-qp", "20" if H * W <= 640 * 480 else "28"]
        extra = [] if self.preset is None else ["-preset", self.preset]
        extra += [] if self.threads is None else ["-threads", str(self.threads)]
        return rate + extra

    def open(self) -> VideoWriter:
        """Start ffmpeg on a temporary name beside ``path`` (and the thread that feeds it)."""
        H, W = self.shape
        if H < 1 or W < 1 or not (np.isfinite(self.fps) and self.fps > 0):
            raise ConfigError(f"{self.path}: cannot write a {H}x{W} video at {self.fps} fps")
        q = self.queue_size
        if isinstance(q, bool) or not isinstance(q, int) or q < 0:
            raise ConfigError(f"{self.path}: queue_size must be an integer >= 0, got {q!r}")
        iio = _ffmpeg()
        # the temporary name keeps .mp4, from which ffmpeg picks the container
        self._atomic = atomic_path(self.path)
        self._tmp = self._atomic.__enter__()
        even = H % 2 == 0 and W % 2 == 0
        self._error = None
        try:
            self._gen = iio.write_frames(
                str(self._tmp),
                (W, H),
                fps=float(self.fps),
                codec="h264",
                pix_fmt_out="yuv420p" if even else "yuv444p",
                quality=None,
                macro_block_size=1,  # never rescale: the frames are the pixels to store
                ffmpeg_log_level="error",
                output_params=self._output_params(),
            )
            self._gen.send(None)  # starts ffmpeg
            if self.queue_size > 0:
                self._queue = queue.Queue(maxsize=self.queue_size)
                self._pump = threading.Thread(
                    target=self._feed, args=(self._gen, self._queue), daemon=True,
                    name=f"VideoWriter({self.path.name})",
                )  # fmt: skip
                self._pump.start()
        except BaseException:
            self._discard()
            raise
        return self

    def _feed(self, gen: Any, frames: queue.Queue[Any]) -> None:
        """The encoder thread: pipe queued frames to ffmpeg until :data:`_STOP`. After a failure
        it keeps taking (and dropping) frames, so that a ``write`` never waits on a full queue
        that nobody empties; the failure is raised in the writer's thread."""
        while True:
            frame = frames.get()
            if frame is _STOP:
                return
            if self._error is None:
                try:
                    gen.send(frame)
                except BaseException as exc:  # re-raised in the writer's thread
                    self._error = exc

    def write(self, frame: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 RGB frame (copied: the caller may reuse its array)."""
        if self._gen is None:
            raise ConfigError(f"{self.path}: VideoWriter.write before open()")
        if frame.dtype != np.uint8 or frame.shape != (*self.shape, 3):
            raise ConfigError(
                f"{self.path}: frame is {frame.shape} {frame.dtype}, expected "
                f"{(*self.shape, 3)} uint8"
            )
        if self._queue is None:
            try:
                self._gen.send(np.ascontiguousarray(frame))
            except OSError as exc:  # ffmpeg exited: imageio-ffmpeg reports the broken pipe
                self._fail(exc)
        else:
            if self._error is not None:
                self._fail(self._error)
            self._queue.put(np.array(frame, dtype=np.uint8, order="C"))  # a copy
        self.frames_written += 1

    def _fail(self, exc: BaseException) -> None:
        """Remove the partial file and raise ``exc`` as one line naming the file."""
        self._discard()
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise DatasetError(f"{self.path}: ffmpeg failed while writing ({first[:120]})") from None

    def _join(self) -> None:
        """Let the encoder thread pipe what is queued, and wait for it to end."""
        pump, frames, self._pump, self._queue = self._pump, self._queue, None, None
        if pump is not None and frames is not None:
            frames.put(_STOP)  # never waits long: the thread always empties the queue
            pump.join()

    def close(self) -> None:
        """Finish the file and rename it to ``path`` (idempotent)."""
        if self._gen is None:
            return
        self._join()
        if self._error is not None:
            self._fail(self._error)
        gen, self._gen = self._gen, None
        gen.close()  # closes ffmpeg's stdin and waits for it to exit
        tmp, atomic, self._atomic = self._tmp, self._atomic, None
        if tmp is None or not tmp.is_file() or tmp.stat().st_size == 0:
            self._atomic = atomic
            self._discard()
            raise DatasetError(f"{self.path}: ffmpeg wrote no video")
        atomic.__exit__(None, None, None)

    def _discard(self) -> None:
        """Stop ffmpeg and remove the temporary file; ``path`` stays untouched."""
        self._join()
        if self._gen is not None:
            gen, self._gen = self._gen, None
            gen.close()
        atomic, self._atomic = self._atomic, None
        if atomic is not None:
            err = RuntimeError("video discarded")
            atomic.__exit__(RuntimeError, err, None)  # atomic_path removes the temporary file

    def __enter__(self) -> VideoWriter:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close()
        else:
            self._discard()


def write_video(path: str | os.PathLike[str], frames: np.ndarray, fps: float) -> None:
    """Write (T, H, W, 3) uint8 RGB frames as an H.264 mp4, atomically (:class:`VideoWriter`)."""
    if frames.ndim != 4 or len(frames) == 0:
        raise ConfigError(f"{path}: expected (T, H, W, 3) frames with T >= 1, got {frames.shape}")
    with VideoWriter(path, frames.shape[1:3], fps) as w:
        for f in frames:
            w.write(f)
