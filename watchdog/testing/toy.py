"""A small analytic 2D pick-and-place generator, for fast unit tests (no physics, no rendering).

Task ``toy_pick_place``: a gripper moves two objects, ``a`` then ``b``, from random start spots to
targets fixed relative to an anchor point. Nominal variability: start spots, a global workspace
shift, a speed factor (±20 %) and pixel noise. A failure is an injectable target offset for one
object; its onset is the first step at which the episode departs from the nominal one with the
same seed (the carry of that object towards the wrong target).
"""

from __future__ import annotations

import numpy as np

from watchdog.core.episode import NOMINAL, Episode

TASK = "toy_pick_place"
ENTITIES = ("a", "b", "gripper")
CLASSES = (0, 1, 2)
IMAGE_SIZE = (128, 128)  # (H, W)
FPS = 15.0


def _segment(p0: np.ndarray, p1: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) points from p0 to p1 with a smooth (cosine) speed profile, p1 excluded."""
    s = 0.5 - 0.5 * np.cos(np.pi * np.arange(n) / n)
    return p0[None] + s[:, None] * (p1 - p0)[None]


def toy_episode(
    seed: int,
    *,
    offset: tuple[float, float] | None = None,
    offset_object: int = 1,
    noise_px: float = 0.3,
    episode_id: str | None = None,
) -> Episode:
    """Roll out one toy episode.

    Args:
        seed: Seeds every random choice; the same seed gives the same episode.
        offset: Pixel offset (dx, dy) added to one object's target: the failure. None = nominal.
        offset_object: Which object (0 = ``a``, 1 = ``b``) gets the offset.
        noise_px: Std of the Gaussian pixel noise added to every track.
        episode_id: Defaults to ``toy-<seed>[-misplacement]``.

    Returns:
        An Episode with C = 3 entities; T varies with the speed factor.
    """
    rng = np.random.default_rng([seed, 0])
    noise_rng = np.random.default_rng([seed, 1])
    shift = rng.uniform(-8, 8, size=2)
    speed = rng.uniform(0.8, 1.2)
    anchor = np.array([64.0, 64.0]) + shift
    starts = [np.array([24.0, 100.0]), np.array([104.0, 100.0])]
    starts = [s + shift + rng.uniform(-6, 6, size=2) for s in starts]
    targets = [anchor + np.array([-20.0, -30.0]), anchor + np.array([20.0, -30.0])]
    targets = [t + rng.uniform(-1, 1, size=2) for t in targets]
    home = anchor + np.array([0.0, 40.0])
    fail_targets = [t.copy() for t in targets]
    if offset is not None:
        fail_targets[offset_object] = targets[offset_object] + np.asarray(offset, dtype=float)

    def plan(tgts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, int]:
        n_move = max(4, round(14 / speed))
        n_carry = max(4, round(18 / speed))
        grip: list[np.ndarray] = []
        objs: list[list[np.ndarray]] = [[], []]
        obj_pos = [s.copy() for s in starts]
        g = home.copy()
        carry_start = [0, 0]
        for k in range(2):
            seg = _segment(g, obj_pos[k], n_move)
            grip.append(seg)
            for j in range(2):
                objs[j].append(np.repeat(obj_pos[j][None], n_move, 0))
            carry_start[k] = sum(len(x) for x in grip)
            seg = _segment(obj_pos[k], tgts[k], n_carry)
            grip.append(seg)
            for j in range(2):
                objs[j].append(seg if j == k else np.repeat(obj_pos[j][None], n_carry, 0))
            obj_pos[k] = tgts[k].copy()
            g = tgts[k].copy()
        tail = _segment(g, home, n_move)
        grip.append(np.vstack([tail, home[None]]))
        for j in range(2):
            objs[j].append(np.repeat(obj_pos[j][None], n_move + 1, 0))
        G = np.vstack(grip)
        objs_arr = np.stack([np.vstack(o) for o in objs], axis=1)
        return np.concatenate([objs_arr, G[:, None]], axis=1), np.array(carry_start), len(G)

    pos, _, T = plan(fail_targets)
    nominal_pos, _, _ = plan(targets)
    pos = pos + noise_rng.normal(0, noise_px, size=pos.shape)
    labels = np.zeros(T, np.int8)
    onset = None
    failure = NOMINAL
    if offset is not None:
        nominal_noisy = nominal_pos + np.random.default_rng([seed, 1]).normal(
            0, noise_px, size=pos.shape
        )
        differs = np.abs(pos - nominal_noisy).max(axis=(1, 2)) > 1e-12
        if differs.any():
            onset = int(np.argmax(differs))
            labels[onset:] = 1
            failure = "misplacement"
    return Episode(
        task=TASK,
        entity_names=ENTITIES,
        entity_classes=np.array(CLASSES),
        positions=pos,
        valid=np.ones((T, 3), bool),
        labels=labels,
        image_size=IMAGE_SIZE,
        fps=FPS,
        failure=failure,
        onset_step=onset,
        seed=seed,
        episode_id=episode_id or (f"toy-{seed}" + ("" if onset is None else "-misplacement")),
        meta={
            "generator": "watchdog.testing.toy.toy_episode",
            "offset": None if offset is None else list(offset),
        },
    )


def toy_dataset(
    n_nominal: int, n_failure: int, seed: int = 0, offset_px: float = 18.0
) -> tuple[list[Episode], list[Episode]]:
    """``n_nominal`` nominal episodes and ``n_failure`` misplacements, seeds derived from ``seed``."""
    nominal = [toy_episode(seed * 10_000 + i) for i in range(n_nominal)]
    rng = np.random.default_rng([seed, 99])
    failures = []
    for i in range(n_failure):
        ang = rng.uniform(0, 2 * np.pi)
        off = (offset_px * np.cos(ang), offset_px * np.sin(ang))
        failures.append(
            toy_episode(seed * 10_000 + 5_000 + i, offset=off, offset_object=int(rng.integers(2)))
        )
    return nominal, failures
