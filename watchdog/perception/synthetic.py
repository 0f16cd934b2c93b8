"""A tiny synthetic video with ground-truth segmentation, for fast perception tests and demos.

Flat-coloured shapes move on a textured background; the last entity (a dark "gripper" bar)
passes over the first object, which is fully hidden for a few frames (a degenerate mask).
"""

from __future__ import annotations

import numpy as np

COLOURS = ((230, 200, 40), (40, 120, 230), (230, 60, 60), (60, 200, 90), (240, 240, 235))
GRIPPER = (50, 50, 58)


def moving_shapes(
    T: int = 30,
    size: tuple[int, int] = (96, 96),
    n_objects: int = 3,
    seed: int = 0,
    occlude: bool = True,
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Frames and entity images of moving shapes.

    Args:
        T: Frames.
        size: (H, W).
        n_objects: Coloured objects (1..5); a gripper bar is added as the last entity.
        seed: Background texture and paths.
        occlude: The gripper bar stops over object 0 for a few middle frames.

    Returns:
        frames (T, H, W, 3) uint8, entity_images (T, H, W) int32 (-1 background), entity names
        (``obj0``, ..., ``gripper``).
    """
    if not 1 <= n_objects <= len(COLOURS):
        raise ValueError(f"n_objects must be in 1..{len(COLOURS)}")
    rng = np.random.default_rng(seed)
    H, W = size
    yy, xx = np.mgrid[0:H, 0:W]
    base = np.stack([120 + 30 * xx / W, 85 + 20 * yy / H, 55 + 0 * xx], axis=-1) + rng.normal(
        0, 4, (H, W, 1)
    )
    base = np.clip(base, 0, 255)
    r = max(4, min(H, W) // 12)
    starts = np.stack(
        [rng.uniform(0.2 * W, 0.8 * W, n_objects), rng.uniform(0.3 * H, 0.8 * H, n_objects)], 1
    )
    vel = rng.uniform(-0.25, 0.25, (n_objects, 2)) * (min(H, W) / max(T, 1))
    frames = np.empty((T, H, W, 3), np.uint8)
    ent = np.full((T, H, W), -1, np.int32)
    names = (*(f"obj{i}" for i in range(n_objects)), "gripper")
    gw, gh = max(6, W // 5), max(4, H // 8)
    for t in range(T):
        img = base.copy()
        e = np.full((H, W), -1, np.int32)
        centres = starts + vel * t
        for i, (cx, cy) in enumerate(centres):
            if i % 2 == 0:
                m = (xx - cx) ** 2 + (yy - cy) ** 2 <= r**2
            else:
                m = (np.abs(xx - cx) <= r) & (np.abs(yy - cy) <= 0.6 * r)
            img[m] = COLOURS[i]
            e[m] = i
        # gripper: sweeps from the top-left to over object 0, dwells there, then leaves
        a = t / max(T - 1, 1)
        target = centres[0]
        if occlude and 0.4 <= a <= 0.55:
            gx, gy = target
        else:
            s = min(1.0, a / 0.4) if a < 0.4 else max(0.0, 1 - (a - 0.55) / 0.45)
            gx = 0.15 * W + s * (target[0] - 0.15 * W)
            gy = 0.12 * H + s * (target[1] - 0.12 * H)
        g = (np.abs(xx - gx) <= gw) & (np.abs(yy - gy) <= gh + (r if occlude else 0))
        img[g] = GRIPPER
        e[g] = n_objects
        frames[t] = np.clip(img, 0, 255).astype(np.uint8)
        ent[t] = e
    return frames, ent, names
