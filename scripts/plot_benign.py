"""Contact sheet of the domain-randomisation benign variations (issue 18 item 5).

Renders the same table-setting episode (same scene seed) nominally and under each new benign
variation, and tiles one frame of each (the frame at ``--time`` seconds) into
``docs/benign_variations.png``: one row per seed, the nominal frame first. Each tile is captioned
with the variation and the drawn parameters that matter.

Run: ``MUJOCO_GL=egl .venv/bin/python scripts/plot_benign.py [--seeds 3 4] [--size 224]``

``--success N`` instead measures the task success of ``object_size`` (the one variation that
changes physics) over scene seeds 0..N-1 of both tasks, next to the nominal episodes of the same
seeds (physics only, no rendering), and prints one line per task.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import failure_injectors as fi  # noqa: E402  (imports sim_tasks: sets MUJOCO_GL first)
from sim_tasks import rollout, scene_rng  # noqa: E402

MODES = tuple(m for m in fi.BENIGN if m not in fi.DEFAULT_BENIGN)  # the opt-in variations
CAPTION = 30
PAD = 4


def caption(mode: str, p: dict[str, Any]) -> str:
    """Two short lines naming the variation and its drawn parameters."""
    if mode == "object_size":
        return mode + "\n" + " ".join(f"{k[:5]} x{v:.2f}" for k, v in p["scale"].items())
    if mode in ("table_texture", "background"):
        return f"{mode}\n{p['texture']}, repeat {p['repeat']:.1f}"
    if mode == "light_direction":
        cast = "warm" if p["color"][0] > p["color"][2] else "cool"
        return f"{mode}\nazimuth {math.degrees(p['azimuth']):+.0f}, {math.degrees(p['tilt']):.0f} deg lower, {cast}"
    if mode == "camera_pose":
        return (
            f"{mode}\naz {math.degrees(p['azimuth']):+.0f} el {math.degrees(p['elevation']):+.0f} "
            f"roll {math.degrees(p['roll']):+.0f} deg, x{p['distance']:.2f}"
        )
    if mode == "object_color":
        return f"{mode}\nevery object recoloured"
    return "nominal\n"


def frame(scene: Any, seed: int, size: int, index: int) -> np.ndarray:
    """(size, size, 3) uint8 frame ``index`` of the episode of ``seed`` on ``scene``."""
    out: dict[str, np.ndarray] = {}

    def keep(i: int, rgb: np.ndarray, ent: np.ndarray) -> None:
        out["rgb"] = rgb.copy()

    rollout(scene, seed, render=True, image_size=(size, size), max_frames=index + 1, on_frame=keep)
    return out["rgb"]


def row(task: str, seed: int, size: int, t: float) -> list[tuple[np.ndarray, str]]:
    """The nominal frame and one frame per variation of ``seed``, with captions."""
    base = fi.get_scene(task)
    index = int(t * base.default_fps)
    tiles = [(frame(base, seed, size, index), f"nominal\nseed {seed}, t = {t:.0f} s")]
    for mode in MODES:
        inj = fi.make_injector(mode, task)
        base.reset(scene_rng(seed))
        params = inj.sample(fi.injector_rng(seed, mode), base, base.make_plan())
        scene = base.with_variation(inj.hooks(params).variation)
        tiles.append((frame(scene, seed, size, index), caption(mode, params)))
    return tiles


def sheet(rows: list[list[tuple[np.ndarray, str]]], size: int) -> Any:
    from PIL import Image, ImageDraw, ImageFont

    cols = len(rows[0])
    w, h = size + 2 * PAD, size + 2 * PAD + CAPTION
    out = Image.new("RGB", (cols * w, len(rows) * h), (255, 255, 255))
    draw = ImageDraw.Draw(out)
    try:
        font = ImageFont.load_default(size=11)
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    for r, tiles in enumerate(rows):
        for c, (img, text) in enumerate(tiles):
            out.paste(Image.fromarray(img), (c * w + PAD, r * h + PAD))
            draw.multiline_text(
                (c * w + PAD, r * h + size + PAD + 2), text, fill=(0, 0, 0), font=font
            )
    return out


def success(n: int) -> None:
    """Print object_size's and the nominal task success over seeds 0..n-1 per task."""
    for task in fi.TASKS:
        ok = {"nominal": 0, "object_size": 0}
        for seed in range(n):
            for mode, benign in (("nominal", ()), ("object_size", ("object_size",))):
                ep = fi.make_episode(task, seed, benign=benign, check=False)
                ok[mode] += bool(ep.meta["outcome"]["task_success"])
        print(f"{task}: object_size {ok['object_size']}/{n}, nominal {ok['nominal']}/{n}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="table_setting")
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 4])
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--time", type=float, default=6.0, help="seconds into the episode")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benign_variations.png")
    ap.add_argument("--success", type=int, default=0, metavar="N", help="measure success instead")
    a = ap.parse_args(argv)
    if a.success:
        success(a.success)
        return
    rows = [row(a.task, s, a.size, a.time) for s in a.seeds]
    from watchdog.io.atomic import atomic_path

    with atomic_path(a.out) as tmp:
        sheet(rows, a.size).save(tmp, format="PNG")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
