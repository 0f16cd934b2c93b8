"""Render one episode per mode and tile their last frames into docs/modes_<task>.png (Fig. 7).

Borders: none for nominal, orange for benign variations, red for failures. Each tile shows the
episode's last frame, except ``order_violation``, whose final arrangement can be correct: its
tile shows the frame where the out-of-order object is carried (the failure itself), and says so.
A small strip under each tile gives the mode, the seed, the onset frame and T.

Run: ``MUJOCO_GL=egl .venv/bin/python scripts/make_mode_grid.py [--tasks ...] [--size 256]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import failure_injectors as fi  # noqa: E402  (imports sim_tasks: sets MUJOCO_GL first)
from failure_injectors.generate import episode_seed  # noqa: E402
from watchdog.core.episode import Episode  # noqa: E402

RED = (220, 30, 30)
ORANGE = (245, 150, 20)
GREY = (90, 90, 90)
BORDER = 6
CAPTION = 36


class FrameKeeper:
    """``on_frame`` callback keeping the latest frame and, optionally, one wanted frame."""

    def __init__(self, want: int | None = None) -> None:
        self.want = want
        self.frames: dict[int, np.ndarray] = {}

    def __call__(self, i: int, rgb: np.ndarray, ent: np.ndarray) -> None:
        self.frames[i] = rgb.copy()
        if i - 1 != self.want:
            self.frames.pop(i - 1, None)


def describe(mode: str, ep: Episode) -> str:
    """One line saying what was injected."""
    inj = ep.meta["injection"]
    if inj is None:
        bp = ep.meta["benign_params"].get(mode)
        if mode == "distractor":
            return f"{bp['motion']} {bp['shape']}, not an entity"
        if mode == "camera_shift":
            t = np.linalg.norm(bp["translation"]) * 100
            a = np.linalg.norm(bp["aim"]) * 100
            return f"eye moved {t:.1f} cm, aim {a:.1f} cm"
        if mode == "lighting":
            return f"key light x{bp['scale']:.2f}, headlight x{bp['headlight']:.2f}"
        return "expert demonstration"
    p = inj["params"]
    if mode == "misplacement":
        where = f" ({p['side']} its bin)" if "side" in p else ""
        return f"{p['obj']} offset {p['magnitude'] * 100:.1f} cm{where}"
    if mode == "swap":
        return f"{p['pair'][0]} <-> {p['pair'][1]}"
    if mode == "drop":
        return f"{p['obj']} dropped at {p['fraction']:.2f} of its {p['phase']}"
    if mode == "missed_object":
        return f"{p['obj']} never picked"
    if mode == "wrong_bin":
        return f"{p['obj']} -> {p['bin']}"
    if mode == "order_violation":
        return f"{p['moved']} picked before {p['before']}"
    return ""


def render_mode(task: str, mode: str, size: int, seed: int) -> tuple[np.ndarray, str]:
    """(H, W, 3) frame of the first valid episode of ``mode`` and its caption."""
    failure = mode if mode in fi.FAILURES else None
    benign = [mode] if mode in fi.BENIGN else []
    for k in range(20):
        s = episode_seed(seed, "test", mode, k)
        for attempt in range(5):
            want = None
            if mode == "order_violation":
                # the frame the moved object is on its way (from a physics-only probe)
                try:
                    probe = fi.make_episode(task, s, failure, benign, attempt=attempt)
                except fi.InjectionError as exc:
                    if exc.retry == "scene":  # no attempt can pass on this scene seed
                        break
                    continue
                moved = probe.meta["injection"]["params"]["moved"]
                grasp = next(
                    e["frame"]
                    for e in probe.meta["events"]
                    if e["event"] == "grasp" and e["obj"] == moved
                )
                want = grasp + int(0.8 * probe.fps)
            keep = FrameKeeper(want)
            try:
                ep = fi.make_episode(
                    task,
                    s,
                    failure,
                    benign,
                    render=True,
                    perception="mask",
                    image_size=(size, size),
                    attempt=attempt,
                    on_frame=keep,
                )
            except fi.InjectionError as exc:
                if exc.retry == "scene":
                    break
                continue
            idx = ep.T - 1 if want is None else want
            onset = "-" if ep.onset_step is None else str(ep.onset_step)
            what = "last frame" if want is None else f"frame {idx}"
            caption = f"{mode}  ({what}, onset {onset}, T {ep.T})\n{describe(mode, ep)}"
            return keep.frames[idx], caption
    raise RuntimeError(f"{task}/{mode}: no valid episode")


def tile(img: np.ndarray, caption: str, colour: tuple[int, int, int] | None) -> np.ndarray:
    from PIL import Image, ImageDraw, ImageFont

    h, w = img.shape[:2]
    out = Image.new("RGB", (w + 2 * BORDER, h + 2 * BORDER + CAPTION), (255, 255, 255))
    if colour is not None:
        ImageDraw.Draw(out).rectangle([0, 0, w + 2 * BORDER - 1, h + 2 * BORDER - 1], fill=colour)
    out.paste(Image.fromarray(img), (BORDER, BORDER))
    draw = ImageDraw.Draw(out)
    try:
        font = ImageFont.load_default(size=12)
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    draw.multiline_text((BORDER, h + 2 * BORDER + 2), caption, fill=(0, 0, 0), font=font)
    return np.asarray(out)


def grid(task: str, size: int, seed: int, cols: int) -> np.ndarray:
    modes = ["nominal", *fi.benign_modes(task), *fi.failure_modes(task)]
    tiles = []
    for mode in modes:
        img, caption = render_mode(task, mode, size, seed)
        colour = RED if mode in fi.FAILURES else ORANGE if mode in fi.BENIGN else None
        tiles.append(tile(img, caption, colour))
        print(f"{task}: {caption.splitlines()[0]}", flush=True)
    th, tw = tiles[0].shape[:2]
    rows = -(-len(tiles) // cols)
    canvas = np.full((rows * th, cols * tw, 3), 255, dtype=np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        canvas[r * th : (r + 1) * th, c * tw : (c + 1) * tw] = t
    return canvas


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=",".join(fi.TASKS))
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cols", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "docs"))
    a = ap.parse_args(argv)
    from PIL import Image

    for task in [t for t in a.tasks.split(",") if t]:
        canvas = grid(task, a.size, a.seed, a.cols)
        path = Path(a.out) / f"modes_{task}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(canvas).save(path, optimize=True)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
