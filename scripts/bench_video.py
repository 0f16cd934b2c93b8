#!/usr/bin/env python
"""Benchmark video decoding backends on our own mp4s (not a test): speed, frame counts, pixels.

For every ``*.mp4`` under the given dataset directories (written by ``watchdog generate --video``,
i.e. by :class:`watchdog.io.video.VideoWriter`), each candidate backend decodes the whole file
to (T, H, W, 3) uint8 RGB ``--repeats`` times; reported per backend:

* ``fps``: decoded frames per second, median over repeats and files (one core, wall clock);
* ``decoded``: frames the backend returned; ``reported``: the count the container header
  gives to that backend (OpenCV ``CAP_PROP_FRAME_COUNT``, PyAV ``stream.frames``,
  imageio-ffmpeg ``count_frames_and_secs``, which demuxes the file); ``written``: the episode's
  ``T`` in the dataset (one frame written per recorded step), so all three must agree;
* ``pixels``: whether the frames equal OpenCV's exactly (the reference: every reader the project
  had before the one reader was OpenCV's, and FIDeL features, tracker outputs and scores were
  computed from its pixels), else the largest absolute difference and the share of differing
  values;
* ``truncated``: frames decoded from the first half of the file's bytes, or the error.

Candidates: OpenCV's bundled FFmpeg (``cv2.VideoCapture``), imageio-ffmpeg (the ffmpeg binary
through a pipe, ``-pix_fmt rgb24``) and PyAV (libav* in-process, ``to_ndarray("rgb24")``), each
where installed, at each library's default decoder threads (``--threads 1``: all single-threaded).
"Other codecs" are the first 90 frames of the first video re-encoded as mpeg4 (OpenCV's writer,
as LeRobot span cuts were), MJPG AVI (the tests' fixtures) and odd-sized H.264 (yuv444p).

Measured 2026-12-15 on the 2-core CPU machine (shared with other jobs: fps moves by ~±30 % from
run to run; OpenCV 5.1.0, imageio-ffmpeg 0.8.2 with ffmpeg n9.0.2, PyAV 18.1.1) on 14 videos of
three generated datasets (256², H.264 yuv420p, 243-442 frames; table setting at 15 fps,
conveyor sorting at 30 fps)::

    .venv/bin/watchdog generate --task table_setting --video --train 2 --calib 1 \
        --test-per-mode 0 --out /tmp/h1data --workers 1
    .venv/bin/watchdog generate --task table_setting --video --train 1 --calib 0 \
        --test-per-mode 1 --out /tmp/h1data2 --workers 1
    .venv/bin/watchdog generate --task conveyor_sorting --video --train 1 --calib 0 \
        --test-per-mode 0 --out /tmp/h1data3 --workers 1
    .venv/bin/python scripts/bench_video.py /tmp/h1data /tmp/h1data2 /tmp/h1data3 --repeats 5 \
        [--threads 1]

    decode fps, median      our mp4s        other codecs    decoded =     pixels
    (default | 1 thread)                                     reported =    vs OpenCV
                                                             written
    opencv                  5045 | 3960     4390 | 4593      14/14, 3/3    (reference)
    imageio-ffmpeg          2373 | 2079      939 | 1151      14/14, 3/3    identical
    pyav                    4605 | 4069     4681 | 4466      14/14, 3/3    identical

    truncated (first half of the bytes): our mp4s keep their index (moov) at the end, so no
    backend opens them; the MJPG AVI decodes 46 of its 90 listed frames in all three.

Every backend decodes the same pixels and exact counts, so speed decides between OpenCV and
PyAV (a tie within noise) and imageio-ffmpeg (half as fast: every frame crosses a pipe); the
one reader (:mod:`watchdog.io.video`) stays on OpenCV, which needs no new dependency (both
video extras already require it) and whose pixels every earlier reader returned.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

Frames = np.ndarray  # (T, H, W, 3) uint8 RGB
ONE_THREAD = False  # --threads 1: every decoder single-threaded (else each library's default)


def _opencv_decode(path: str) -> Frames:
    import cv2

    if ONE_THREAD:
        cap = cv2.VideoCapture(path, cv2.CAP_FFMPEG, [cv2.CAP_PROP_N_THREADS, 1])
    else:
        cap = cv2.VideoCapture(path)  # as watchdog.io.video opens it
    if not cap.isOpened():
        raise RuntimeError("cannot open")
    frames = []
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    finally:
        cap.release()
    if not frames:
        raise RuntimeError("no frame decoded")
    return np.stack(frames)


def _opencv_count(path: str) -> int:
    import cv2

    cap = cv2.VideoCapture(path)
    try:
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()


def _imageio_decode(path: str) -> Frames:
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(path, input_params=["-threads", "1"] if ONE_THREAD else None)
    meta = next(gen)
    w, h = meta["size"]
    frames = [np.frombuffer(b, np.uint8).reshape(h, w, 3) for b in gen]
    if not frames:
        raise RuntimeError("no frame decoded")
    return np.stack(frames)


def _imageio_count(path: str) -> int:
    import imageio_ffmpeg

    return int(imageio_ffmpeg.count_frames_and_secs(path)[0])


def _pyav_decode(path: str) -> Frames:
    import av

    with av.open(path) as c:
        s = c.streams.video[0]
        s.thread_type = "NONE" if ONE_THREAD else "AUTO"
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(s)]
    if not frames:
        raise RuntimeError("no frame decoded")
    return np.stack(frames)


def _pyav_count(path: str) -> int:
    import av

    with av.open(path) as c:
        return int(c.streams.video[0].frames)


Backend = tuple[Callable[[str], Frames], Callable[[str], int]]


def backends() -> dict[str, Backend]:
    """The candidates installed here, OpenCV (the reference) first."""
    out: dict[str, Backend] = {}
    for name, mod, fns in (
        ("opencv", "cv2", (_opencv_decode, _opencv_count)),
        ("imageio-ffmpeg", "imageio_ffmpeg", (_imageio_decode, _imageio_count)),
        ("pyav", "av", (_pyav_decode, _pyav_count)),
    ):
        try:
            __import__(mod)
        except ImportError:
            print(f"{name}: not installed, skipped", file=sys.stderr)
            continue
        out[name] = fns
    return out


def _written(videos: list[Path]) -> dict[Path, int]:
    """Episode length ``T`` of each video's episode (the frames the writer was given)."""
    from watchdog.formats import load_episodes

    out: dict[Path, int] = {}
    for root in {v.parents[2] for v in videos}:  # <dataset>/videos/<split>/<id>.mp4
        for split in ("train", "calib", "test"):
            if (root / f"{split}.h5").is_file():
                for ep in load_episodes(root, split):
                    p = ep.video_path()
                    if p is not None:
                        out[Path(p).resolve()] = ep.T
    return out


def _other_codecs(src: Path, tmp: Path, n: int = 90) -> dict[Path, int]:
    """The first ``n`` frames of ``src`` in the other codecs the project reads: mpeg4 (the
    LeRobot span cut, OpenCV's writer), MJPG (tests' fixtures), odd-sized H.264 (yuv444p)."""
    import cv2

    from watchdog.io.video import write_video

    frames = _opencv_decode(str(src))[:n]
    out = {}
    for name, fourcc in (("mpeg4.mp4", "mp4v"), ("mjpg.avi", "MJPG")):
        w = cv2.VideoWriter(
            str(tmp / name), cv2.VideoWriter_fourcc(*fourcc), 15, frames.shape[2:0:-1]
        )
        for f in frames:
            w.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        w.release()
        out[tmp / name] = len(frames)
    write_video(tmp / "odd-h264.mp4", frames[:, :-1, :-3], fps=15.0)
    out[tmp / "odd-h264.mp4"] = len(frames)
    return out


def _truncated(decode: Callable[[str], Frames], path: Path, tmp: Path) -> str:
    half = tmp / f"half-{path.name}"
    half.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    try:
        return f"{len(decode(str(half)))} frames"
    except Exception as exc:  # the benchmark reports whatever each backend does
        return f"error: {(str(exc).strip().splitlines() or [type(exc).__name__])[0][:40]}"


def _measure(videos: dict[Path, int], cands: dict[str, Backend], repeats: int, tmp: Path) -> dict:
    rows: dict[str, dict[str, list]] = {
        n: {"fps": [], "counts": [], "diff": [], "trunc": []} for n in cands
    }
    for v, written in videos.items():
        ref: np.ndarray | None = None
        for name, (decode, count) in cands.items():
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                frames = decode(str(v))
                times.append(time.perf_counter() - t0)
            rows[name]["fps"].append(len(frames) / statistics.median(times))
            rows[name]["counts"].append((len(frames), count(str(v)), written))
            ref = frames if ref is None else ref
            if ref.shape != frames.shape:
                rows[name]["diff"].append((10**9, 1.0))
            else:
                d = np.abs(ref.astype(np.int16) - frames.astype(np.int16))
                rows[name]["diff"].append((int(d.max()), float((d > 0).mean())))
            rows[name]["trunc"].append(_truncated(decode, v, tmp))
        print(f"{v.name}: {[rows[n]['counts'][-1] for n in cands]}", file=sys.stderr)
    return rows


def _table(title: str, videos: dict[Path, int], rows: dict) -> None:
    print(f"\n{title}: {len(videos)} videos")
    print(f"{'backend':<15} {'fps':>6}  {'counts agree':<13} {'pixels vs opencv':<28} truncated")
    for name, r in rows.items():
        agree = sum(d == rep == w for d, rep, w in r["counts"])
        worst = max(r["diff"])
        px = "identical" if worst[0] == 0 else f"max |d| {worst[0]}, {100 * worst[1]:.2f} % differ"
        print(
            f"{name:<15} {statistics.median(r['fps']):6.0f}  {agree:>2}/{len(videos):<10} "
            f"{px:<28} {sorted(set(r['trunc']))}"
        )
    for name, r in rows.items():
        for v, c in zip(videos, r["counts"], strict=True):
            if len(set(c)) != 1:
                print(f"  {name} {v.name}: decoded {c[0]}, reported {c[1]}, written {c[2]}")
        for v, d in zip(videos, r["diff"], strict=True):
            if d[0]:
                print(f"  {name} {v.name}: max |d| {d[0]}, {100 * d[1]:.2f} % of values differ")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("data", nargs="+", type=Path, help="dataset directories with videos/")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", choices=("auto", "1"), default="auto", help="decoder threads")
    a = ap.parse_args(argv)
    global ONE_THREAD
    ONE_THREAD = a.threads == "1"
    found = sorted(p.resolve() for d in a.data for p in d.rglob("*.mp4"))
    if not found:
        print("no mp4 under the given directories", file=sys.stderr)
        return 2
    written = _written(found)
    ours = {v: written.get(v, -1) for v in found}
    cands = backends()
    tmp = Path(tempfile.mkdtemp())
    _table("our mp4s", ours, _measure(ours, cands, a.repeats, tmp))
    other = _other_codecs(found[0], tmp)
    _table("other codecs", other, _measure(other, cands, a.repeats, tmp))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
