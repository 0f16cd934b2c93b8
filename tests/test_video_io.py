"""The one video reader and writer (watchdog.io.video): counts, pixels, bytes, errors, users."""

from __future__ import annotations

import ast
import hashlib
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from watchdog.core.errors import ConfigError, DatasetError
from watchdog.io.video import (
    VideoWriter,
    count_frames,
    probe,
    read_frame,
    read_frames,
    read_frames_at,
    write_video,
)
from watchdog.perception.synthetic import moving_shapes

cv2 = pytest.importorskip("cv2")
imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")

ROOT = Path(__file__).resolve().parents[1]


def _frames(T: int = 23, size: tuple[int, int] = (48, 64), seed: int = 1) -> np.ndarray:
    return moving_shapes(T=T, size=size, n_objects=3, seed=seed)[0]


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def mp4(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    frames = _frames()
    p = tmp_path_factory.mktemp("video") / "clip.mp4"
    write_video(p, frames, fps=15.0)
    return p, frames


def _opencv_loop(path: Path) -> np.ndarray:
    """The decode loop every reader had before the one reader (OpenCV, BGR -> RGB)."""
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        out.append(bgr[..., ::-1])
    cap.release()
    return np.stack(out)


# ----------------------------------------------------------------------- round trip
@pytest.mark.parametrize("size", [(48, 64), (47, 63)])  # yuv420p, and yuv444p for odd sides
def test_round_trip_keeps_every_frame(tmp_path, size) -> None:
    frames = _frames(T=19, size=size)
    p = tmp_path / "v.mp4"
    write_video(p, frames, fps=30.0)
    back = read_frames(p)
    assert back.shape == frames.shape and back.dtype == np.uint8
    info = probe(p)
    assert (info.frames, info.height, info.width, info.codec) == (19, *size, "h264")
    assert info.fps == pytest.approx(30.0) and count_frames(p) == 19
    # lossy, but close: the same images come back (a transposed or BGR frame would not)
    assert np.abs(back.astype(int) - frames).mean() < 3.0


def test_reads_the_same_pixels_as_independent_decoders(mp4) -> None:
    p, _ = mp4
    ours = read_frames(p)
    np.testing.assert_array_equal(ours, _opencv_loop(p))
    gen = imageio_ffmpeg.read_frames(str(p))
    meta = next(gen)
    w, h = meta["size"]
    ffmpeg = np.stack([np.frombuffer(b, np.uint8).reshape(h, w, 3) for b in gen])
    np.testing.assert_array_equal(ours, ffmpeg)
    av = pytest.importorskip("av")
    with av.open(str(p)) as c:
        pyav = np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])
    np.testing.assert_array_equal(ours, pyav)


@settings(max_examples=25, deadline=None)
@given(
    start=st.integers(0, 26),
    length=st.one_of(st.none(), st.integers(0, 30)),
    step=st.integers(1, 7),
)
def test_spans_and_strides_are_slices_of_the_whole(mp4, start, length, step) -> None:
    p, frames = mp4
    whole = read_frames(p)
    stop = None if length is None else start + length
    got = read_frames(p, start, stop, step)
    np.testing.assert_array_equal(got, whole[start:stop:step])
    assert got.shape[1:] == frames.shape[1:]


def test_empty_spans_have_the_frame_size(mp4) -> None:
    p, frames = mp4
    for start, stop in ((0, 0), (5, 5), (40, None), (30, 35)):
        assert read_frames(p, start, stop).shape == (0, *frames.shape[1:])


def test_single_frames_and_index_sets(mp4) -> None:
    p, _ = mp4
    whole = read_frames(p)
    for t in (0, 7, 22):
        np.testing.assert_array_equal(read_frame(p, t), whole[t])
    np.testing.assert_array_equal(read_frames_at(p, [9, 2, 2, 40]), whole[[2, 9]])
    with pytest.raises(DatasetError, match="fewer than 24 frames"):
        read_frame(p, 23)


# ------------------------------------------------------------------ bytes of the writer
def _mediapy() -> object:
    mediapy = pytest.importorskip("mediapy")
    mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())
    return mediapy


@pytest.mark.parametrize("size", [(48, 64), (47, 63)])
def test_write_video_bytes_equal_mediapy_defaults(tmp_path, size) -> None:
    """The writer the benchmark videos had (mediapy.write_video) gave these exact bytes."""
    mediapy = _mediapy()
    frames = _frames(T=17, size=size)
    write_video(tmp_path / "ours.mp4", frames, fps=15.0)
    mediapy.write_video(tmp_path / "old.mp4", frames, fps=15.0)  # type: ignore[attr-defined]
    assert _sha(tmp_path / "ours.mp4") == _sha(tmp_path / "old.mp4")


def test_streaming_writer_bytes_equal_the_old_sim_writer(tmp_path) -> None:
    """The sim rollout's settings (crf 18, ultrafast, one thread) give mediapy's bytes."""
    mediapy = _mediapy()
    frames = _frames(T=21, size=(64, 64))
    with VideoWriter(
        tmp_path / "ours.mp4", (64, 64), 15.0, crf=18, preset="ultrafast", threads=1
    ) as w:
        for f in frames:
            w.write(f)
    old = mediapy.VideoWriter(  # type: ignore[attr-defined]
        tmp_path / "old.mp4",
        shape=(64, 64),
        fps=15.0,
        codec="h264",
        crf=18,
        ffmpeg_args=["-preset", "ultrafast", "-threads", "1"],
    )
    with old as w:
        for f in frames:
            w.add_image(f)
    assert w is old and _sha(tmp_path / "ours.mp4") == _sha(tmp_path / "old.mp4")


def test_rollout_video_is_what_the_writer_makes_of_its_frames(tmp_path) -> None:
    """A simulated episode's mp4 holds every rendered frame, in the writer's exact bytes."""
    pytest.importorskip("mujoco")
    import sim_tasks

    rgb: list[np.ndarray] = []
    ep = sim_tasks.rollout(
        sim_tasks.make_scene("table_setting"),
        3,
        render=True,
        image_size=(64, 64),
        video_path=tmp_path / "sim.mp4",
        on_frame=lambda i, im, ent: rgb.append(im.copy()),
        max_frames=12,
    )
    assert (
        len(rgb)
        == ep.T
        == count_frames(tmp_path / "sim.mp4")
        == len(read_frames(tmp_path / "sim.mp4"))
    )
    with VideoWriter(
        tmp_path / "again.mp4", (64, 64), ep.fps, crf=18, preset="ultrafast", threads=1
    ) as w:
        for f in rgb:
            w.write(f)
    assert _sha(tmp_path / "sim.mp4") == _sha(tmp_path / "again.mp4")
    # the rollout's encoder thread (its default) against frames piped inline, as before
    with VideoWriter(
        tmp_path / "inline.mp4", (64, 64), ep.fps, crf=18, preset="ultrafast", threads=1,
        queue_size=0,
    ) as w:  # fmt: skip
        for f in rgb:
            w.write(f)
    assert _sha(tmp_path / "sim.mp4") == _sha(tmp_path / "inline.mp4")
    assert not list(tmp_path.glob(".*tmp*"))  # the temporary name was renamed away


# ------------------------------------------------------------------ the encoder thread
def _threads() -> set[str]:
    return {t.name for t in threading.enumerate() if t.name.startswith("VideoWriter(")}


@settings(max_examples=6, deadline=None)
@given(queue_size=st.integers(1, 40), T=st.integers(1, 30), seed=st.integers(0, 3))
def test_the_encoder_thread_writes_the_inline_bytes(tmp_path_factory, queue_size, T, seed) -> None:
    """Frames handed to the encoder thread give the bytes of frames piped inline, also when
    the caller reuses one array for every frame (write copies it) and the queue fills up."""
    tmp = tmp_path_factory.mktemp("thread")
    frames = _frames(T=T, size=(32, 48), seed=seed)
    kw = {"crf": 18, "preset": "ultrafast", "threads": 1}
    with VideoWriter(tmp / "inline.mp4", (32, 48), 15.0, queue_size=0, **kw) as w:
        for f in frames:
            w.write(f)
    buf = np.empty_like(frames[0])
    with VideoWriter(tmp / "thread.mp4", (32, 48), 15.0, queue_size=queue_size, **kw) as w:
        assert w._pump is not None and w._pump.is_alive()
        for f in frames:
            buf[...] = f
            w.write(buf[::-1][::-1])  # a view, as the renderer hands over (rows flipped twice)
            buf[...] = 0  # overwritten before ffmpeg could have read it
        assert w.frames_written == T
    assert _sha(tmp / "thread.mp4") == _sha(tmp / "inline.mp4")
    assert sorted(p.name for p in tmp.iterdir()) == ["inline.mp4", "thread.mp4"]
    assert not _threads()  # close ended the thread


def _kill_ffmpeg(tmp: Path) -> None:
    """Kill the ffmpeg writing ``tmp`` and wait until it is dead (its pipe then breaks)."""
    for d in Path("/proc").iterdir():
        try:
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        if d.name.isdigit() and str(tmp).encode() in cmd:
            os.kill(int(d.name), signal.SIGKILL)
            while True:  # dead: its pid's state is Z (zombie) until imageio-ffmpeg reaps it
                try:
                    if (d / "stat").read_text().split(") ")[1][0] == "Z":
                        return
                except OSError:
                    return
                time.sleep(0.01)
    raise AssertionError(f"no ffmpeg process writes {tmp}")


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs /proc")
@pytest.mark.parametrize("where", ["write", "close"])
def test_an_encoder_thread_failure_is_one_line_and_leaves_nothing(tmp_path, where) -> None:
    """ffmpeg dying under the encoder thread is raised in the caller's thread, as one line
    naming the file (by a later write, or by close), and removes the temporary file."""
    p = tmp_path / "v.mp4"
    p.write_bytes(b"old")
    frames = _frames(T=4, size=(128, 128))
    w = VideoWriter(p, (128, 128), 15.0, queue_size=2).open()
    w.write(frames[0])
    assert w._tmp is not None
    _kill_ffmpeg(w._tmp)
    with pytest.raises(DatasetError) as err:
        if where == "write":
            for _ in range(200):  # the frames in the queue go first, then one fails
                w.write(frames[1])
        else:
            w.write(frames[1])
            w.close()
    msg = str(err.value)
    assert len(msg.splitlines()) == 1 and msg.startswith(f"{p}: ffmpeg failed while writing (")
    assert "Broken pipe" in msg
    assert sorted(x.name for x in tmp_path.iterdir()) == ["v.mp4"] and p.read_bytes() == b"old"
    assert not _threads()
    w.close()  # idempotent after the failure: nothing to finish
    with pytest.raises(ConfigError, match="before open"):
        w.write(frames[2])


def test_queue_size_is_checked(tmp_path) -> None:
    for bad in (-1, 1.5, True):
        with pytest.raises(ConfigError, match="queue_size must be an integer >= 0"):
            VideoWriter(tmp_path / "w.mp4", (48, 64), 15.0, queue_size=bad).open()  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- bad input
def test_missing_garbage_and_empty_files_are_one_line_errors(tmp_path) -> None:
    with pytest.raises(DatasetError, match=r"nope\.mp4: video file does not exist"):
        read_frames(tmp_path / "nope.mp4")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 100)
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    for p in (bad, empty):
        for fn in (read_frames, probe, lambda q: read_frame(q, 0)):
            with pytest.raises(DatasetError, match="cannot read video") as e:
                fn(p)
            assert "\n" not in str(e.value) and str(p) in str(e.value)


def test_truncated_files_are_refused(tmp_path, mp4) -> None:
    p, frames = mp4
    half = tmp_path / "half.mp4"  # our mp4s keep their index at the end: nothing is left
    half.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    with pytest.raises(DatasetError, match="half.mp4: cannot read video"):
        read_frames(half)
    avi = tmp_path / "clip.avi"  # an AVI lists its frame count up front
    w = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"MJPG"), 15, frames.shape[2:0:-1])
    for f in frames:
        w.write(f[..., ::-1])
    w.release()
    assert len(read_frames(avi)) == len(frames)
    cut = tmp_path / "cut.avi"
    cut.write_bytes(avi.read_bytes()[: avi.stat().st_size * 2 // 3])
    with pytest.raises(DatasetError, match=r"cut.avi: video is truncated: \d+ of its 23 frames"):
        read_frames(cut)
    assert len(read_frames(cut, stop=3)) == 3  # the frames before the cut still read


def test_bad_arguments(tmp_path, mp4) -> None:
    p, frames = mp4
    for kw in ({"start": -1}, {"start": 5, "stop": 2}, {"step": 0}):
        with pytest.raises(ConfigError):
            read_frames(p, **kw)
    with pytest.raises(ConfigError, match="expected \\(48, 64, 3\\) uint8"):
        with VideoWriter(tmp_path / "w.mp4", (48, 64), 15.0) as w:
            w.write(frames[0, :10])
    with pytest.raises(ConfigError):
        write_video(tmp_path / "w.mp4", frames[:0], 15.0)
    with pytest.raises(ConfigError):
        write_video(tmp_path / "w.mp4", frames, 0.0)
    assert list(tmp_path.iterdir()) == []  # nothing, not even a temporary file, is left


def test_a_failed_write_leaves_the_old_file(tmp_path) -> None:
    p = tmp_path / "v.mp4"
    write_video(p, _frames(T=5), 15.0)
    before = _sha(p)
    with pytest.raises(RuntimeError, match="boom"):
        with VideoWriter(p, (48, 64), 15.0) as w:
            w.write(_frames(T=1, seed=9)[0])
            raise RuntimeError("boom")
    assert _sha(p) == before and sorted(x.name for x in tmp_path.iterdir()) == ["v.mp4"]


# ------------------------------------------------------------- one reader, one writer
def _video_calls(path: Path) -> set[str]:
    """Video-library names a module uses (imports and attribute chains)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import | ast.ImportFrom):
            mods = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
            )
            found |= {m for m in mods if m.split(".")[0] in ("mediapy", "imageio_ffmpeg", "av")}
        elif isinstance(node, ast.Attribute) and node.attr in ("VideoCapture", "VideoWriter"):
            found.add(f"cv2.{node.attr}")  # (cv2.X, or _cv2().X: whatever the base)
    return found


def test_every_module_reads_and_writes_video_through_io_video() -> None:
    users = {}
    for pkg in ("watchdog", "sim_tasks", "failure_injectors"):
        for f in sorted((ROOT / pkg).rglob("*.py")):
            if used := _video_calls(f):
                users[str(f.relative_to(ROOT))] = used
    assert users == {
        "watchdog/io/video.py": {"cv2.VideoCapture", "imageio_ffmpeg"},
    }
    with pytest.raises(ImportError):
        __import__("watchdog.perception.frames")


def test_consumers_decode_with_the_one_reader(monkeypatch, mp4, tmp_path) -> None:
    """FIDeL, the LeRobot span cut / statistics and the tracking evaluation call it."""
    import watchdog.io.video as video
    from watchdog.detectors import fidel
    from watchdog.evaluation import tracking
    from watchdog.formats import _video
    from watchdog.formats.tracks import VideoRef

    p, _ = mp4
    calls: list[str] = []
    real = video._decode

    def spy(path, keep, stop):
        calls.append(Path(path).name)
        return real(path, keep, stop)

    monkeypatch.setattr(video, "_decode", spy)
    assert fidel.read_frames is video.read_frames and fidel.read_frame is video.read_frame
    assert _video.read_frames is video.read_frames and _video.write_video is video.write_video
    np.testing.assert_array_equal(fidel.read_frame(p, 3), _opencv_loop(p)[3])
    _video.frame_stats(p)
    _video.export(VideoRef(p, 0.4, 1.0), tmp_path / "cut.mp4", 9, 15.0, (48, 64))
    assert calls == ["clip.mp4"] * 3 and count_frames(tmp_path / "cut.mp4") == 9
    src = Path(tracking.__file__).read_text()
    assert "from watchdog.io.video import read_frames" in src
