"""Render one episode per mode and tile their last frames into docs/modes_<task>.png (Fig. 7).

Borders: none for nominal, orange for benign variations, red for failures. Each tile shows the
episode's last frame, except ``order_violation``, whose final arrangement can be correct: its
tile shows the frame where the out-of-order object is carried (the failure itself), and says so.
A small strip under each tile gives the mode, the seed, the onset frame and T.

``--embodiment NAME`` renders the grid with that robot (issue 18 item 7) into
``docs/modes_<task>_<NAME>.png`` (the gripper's grids keep their names), for the tasks the robot
is set up for unless ``--tasks`` says otherwise. ``--sheet`` instead writes one contact sheet
per task, ``docs/embodiments_<task>.png``: the first frame of the same scene seed with each
robot of ``--embodiments`` that is set up for the task (default: every installed robot).

Run: ``MUJOCO_GL=egl .venv/bin/python scripts/make_mode_grid.py [--tasks ...] [--size 256]
[--embodiment panda | --sheet [--embodiments gripper,panda,...]]``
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
from sim_tasks import rollout  # noqa: E402
from sim_tasks.embodiments import (  # noqa: E402
    DEFAULT_EMBODIMENT,
    available_embodiments,
    get_embodiment,
)
from sim_tasks.errors import SimError  # noqa: E402
from watchdog.core.episode import Episode  # noqa: E402
from watchdog.core.errors import WatchdogError  # noqa: E402

RED = (220, 30, 30)
ORANGE = (245, 150, 20)
GREY = (90, 90, 90)
BORDER = 6
CAPTION = 36
TITLE = 22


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


def render_mode(
    task: str, mode: str, size: int, seed: int, embodiment: str = DEFAULT_EMBODIMENT
) -> tuple[np.ndarray, str]:
    """(H, W, 3) frame of the first valid episode of ``mode`` with ``embodiment``, its caption."""
    failure = mode if mode in fi.FAILURES else None
    benign = [mode] if mode in fi.BENIGN else []
    for k in range(20):
        s = episode_seed(seed, "test", mode, k)
        for attempt in range(5):
            want = None
            if mode == "order_violation":
                # the frame the moved object is on its way (from a physics-only probe)
                try:
                    probe = fi.make_episode(
                        task, s, failure, benign, attempt=attempt, embodiment=embodiment
                    )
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
                    embodiment=embodiment,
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
    raise RuntimeError(f"{task}/{mode} ({embodiment}): no valid episode")


def _font():  # type: ignore[no-untyped-def]
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=12)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def tile(img: np.ndarray, caption: str, colour: tuple[int, int, int] | None) -> np.ndarray:
    from PIL import Image, ImageDraw

    h, w = img.shape[:2]
    out = Image.new("RGB", (w + 2 * BORDER, h + 2 * BORDER + CAPTION), (255, 255, 255))
    if colour is not None:
        ImageDraw.Draw(out).rectangle([0, 0, w + 2 * BORDER - 1, h + 2 * BORDER - 1], fill=colour)
    out.paste(Image.fromarray(img), (BORDER, BORDER))
    draw = ImageDraw.Draw(out)
    draw.multiline_text((BORDER, h + 2 * BORDER + 2), caption, fill=(0, 0, 0), font=_font())
    return np.asarray(out)


def mosaic(tiles: list[np.ndarray], cols: int, title: str) -> np.ndarray:
    """Tiles of one shape in rows of ``cols`` under a one-line title strip.

    Shapes: tiles (th, tw, 3) each -> (TITLE + rows * th, cols * tw, 3) uint8.
    """
    from PIL import Image, ImageDraw

    th, tw = tiles[0].shape[:2]
    cols = min(cols, len(tiles))
    rows = -(-len(tiles) // cols)
    canvas = np.full((TITLE + rows * th, cols * tw, 3), 255, dtype=np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        canvas[TITLE + r * th : TITLE + (r + 1) * th, c * tw : (c + 1) * tw] = t
    out = Image.fromarray(canvas)
    ImageDraw.Draw(out).text((BORDER, 4), title, fill=(0, 0, 0), font=_font())
    return np.asarray(out)


def grid(
    task: str, size: int, seed: int, cols: int, embodiment: str = DEFAULT_EMBODIMENT
) -> np.ndarray:
    """The mode grid of ``task`` with ``embodiment``: nominal, benign, then failure tiles."""
    modes = ["nominal", *fi.benign_modes(task), *fi.failure_modes(task)]
    tiles = []
    for mode in modes:
        img, caption = render_mode(task, mode, size, seed, embodiment)
        colour = RED if mode in fi.FAILURES else ORANGE if mode in fi.BENIGN else None
        tiles.append(tile(img, caption, colour))
        print(f"{task}/{embodiment}: {caption.splitlines()[0]}", flush=True)
    return mosaic(tiles, cols, f"{task}, {embodiment} (scene seed {seed}, default test modes)")


def first_frame(task: str, embodiment: str, seed: int, size: int) -> tuple[np.ndarray, str]:
    """(size, size, 3) first frame of scene seed ``seed`` with ``embodiment``, and its caption.

    One rendered frame only (``max_frames=1``): the robot at home over the initial props.
    """
    out: dict[str, np.ndarray] = {}

    def keep(i: int, rgb: np.ndarray, ent: np.ndarray) -> None:
        out["rgb"] = rgb.copy()

    scene = fi.get_scene(task, embodiment)
    ep = rollout(scene, seed, render=True, image_size=(size, size), max_frames=1, on_frame=keep)
    # entities after the objects are the end effectors (one per arm)
    effectors = [e for e in ep.entity_names if e.endswith("gripper")]
    caption = (
        f"{embodiment}  (actions {ep.actions.shape[1]}-D, proprio {ep.proprio.shape[1]}-D)\n"
        f"end effectors: {', '.join(effectors)}"
    )
    return out["rgb"], caption


def sheet(task: str, embodiments: list[str], size: int, seed: int, cols: int) -> np.ndarray:
    """One first-frame tile per robot of ``embodiments`` that is set up for ``task``.

    A robot that cannot build or roll out the scene is left out with one printed line (the
    sheet still shows the others).
    """
    tiles = []
    for name in embodiments:
        emb = get_embodiment(name)
        if emb.tasks and task not in emb.tasks:
            continue
        try:
            img, caption = first_frame(task, name, seed, size)
        except WatchdogError as exc:  # a robot still being set up: report it, draw the others
            print(f"{task}/{name}: left out: {type(exc).__name__}: {exc}", flush=True)
            continue
        tiles.append(tile(img, caption, None))
        print(f"{task}/{name}: {caption.splitlines()[0]}", flush=True)
    if not tiles:
        raise SimError(f"{task}: no embodiment could render")
    return mosaic(tiles, cols, f"{task}: first frame of scene seed {seed} per embodiment")


def grid_tasks(tasks: str | None, embodiment: str) -> list[str]:
    """``--tasks`` as a list, defaulting to the tasks ``embodiment`` is set up for."""
    if tasks is not None:
        return [t for t in tasks.split(",") if t]
    supported = get_embodiment(embodiment).tasks
    return [t for t in fi.TASKS if not supported or t in supported]


def save(canvas: np.ndarray, path: Path) -> None:
    """Write ``canvas`` as an optimised PNG (via a temporary file: no half-written image)."""
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    Image.fromarray(canvas).save(tmp, format="PNG", optimize=True)
    tmp.replace(path)
    print(f"wrote {path} ({path.stat().st_size // 1024} KB)", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=None, help="default: the embodiment's tasks")
    ap.add_argument("--embodiment", default=DEFAULT_EMBODIMENT, help="robot of the mode grid")
    ap.add_argument("--sheet", action="store_true", help="first frame per embodiment instead")
    ap.add_argument("--embodiments", default=None, help="--sheet: default every installed one")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cols", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "docs"))
    a = ap.parse_args(argv)
    out = Path(a.out)
    if a.sheet:
        names = a.embodiments.split(",") if a.embodiments else available_embodiments()
        for task in grid_tasks(a.tasks, DEFAULT_EMBODIMENT):
            save(sheet(task, names, a.size, a.seed, a.cols), out / f"embodiments_{task}.png")
        return 0
    suffix = "" if a.embodiment == DEFAULT_EMBODIMENT else f"_{a.embodiment}"
    for task in grid_tasks(a.tasks, a.embodiment):
        canvas = grid(task, a.size, a.seed, a.cols, a.embodiment)
        save(canvas, out / f"modes_{task}{suffix}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
