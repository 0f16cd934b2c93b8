"""The weight-free OpenCV tracker on a synthetic video with ground-truth masks."""

from __future__ import annotations

import numpy as np
import pytest

from watchdog.core.episode import forward_fill
from watchdog.core.errors import ConfigError
from watchdog.evaluation.tracking import compare_episode, identity_switches
from watchdog.perception import OracleInitialiser, OracleTracker, make_tracker
from watchdog.perception.synthetic import moving_shapes
from watchdog.perception.trackers.opencv import OpenCVTracker

pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def scene() -> tuple[np.ndarray, np.ndarray, tuple[str, ...], np.ndarray, np.ndarray]:
    frames, ent, names = moving_shapes(T=30, size=(96, 96), n_objects=3, seed=0)
    init = OracleInitialiser(ent[0], names).initialise(frames[0], "synthetic")
    return frames, ent, names, init.boxes, init.found


def _gt(ent: np.ndarray, C: int) -> tuple[np.ndarray, np.ndarray]:
    tr = OracleTracker(ent, interpolate=False)
    boxes = np.tile([0.0, 0.0, 2.0, 2.0], (C, 1))
    res = tr.track(np.zeros((*ent.shape, 3), np.uint8), boxes)
    return res.positions, res.valid


def test_color_tracker_follows_masks(scene) -> None:
    frames, ent, names, boxes, found = scene
    gt_pos, gt_val = _gt(ent, len(names))
    tr = make_tracker("opencv").track(frames, boxes, found)
    assert tr.positions.shape == (30, 4, 2) and tr.valid.shape == (30, 4)
    err = np.linalg.norm(tr.positions - gt_pos, axis=-1)[gt_val]
    assert np.median(err) < 1.0 and np.percentile(err, 90) < 2.0
    assert identity_switches(tr.positions, tr.valid, gt_pos, gt_val, 8.0)[0] == 0
    # object 0 is fully hidden by the gripper for a few frames: invalid there, then re-found
    hidden = ~gt_val[:, 0]
    assert hidden.any() and not tr.valid[hidden, 0].any()
    assert tr.valid[-1, 0]
    assert (tr.valid == gt_val).mean() > 0.95


def test_hidden_gap_is_held_causally(scene) -> None:
    """Over the hidden gap the last valid centroid is held (no look-ahead to the reappearance)."""
    frames, _, _, boxes, found = scene
    tr = OpenCVTracker().track(frames, boxes, found)
    gap = np.flatnonzero(~tr.valid[:, 0])
    assert gap.size > 0 and gap[0] > 0
    np.testing.assert_array_equal(
        tr.positions[gap, 0], np.repeat(tr.raw[gap[0] - 1, 0][None], gap.size, 0)
    )
    np.testing.assert_array_equal(tr.positions, forward_fill(tr.raw, tr.valid))
    assert np.isnan(tr.raw[gap, 0]).all()


def test_box_centroid_and_mil_modes_run(scene) -> None:
    frames, _, _, boxes, found = scene
    box = OpenCVTracker(centroid="box").track(frames, boxes, found)
    assert np.isfinite(box.positions).all() and box.info["centroid"] == "box"
    mil = OpenCVTracker(method="mil", centroid="box").track(frames[:6], boxes, found)
    assert mil.valid[0].all() and mil.boxes is not None and mil.boxes.shape == (6, 4, 4)


def test_missing_entity_stays_invalid(scene) -> None:
    frames, _, _, boxes, found = scene
    present = found.copy()
    present[1] = False
    b = boxes.copy()
    b[1] = np.nan
    tr = OpenCVTracker().track(frames[:8], b, present)
    assert not tr.valid[:, 1].any() and np.all(tr.positions[:, 1] == 0)
    assert tr.valid[:, 2].all()


def test_compare_episode_on_tracker(scene) -> None:
    from watchdog.core.episode import Episode

    frames, ent, names, boxes, found = scene
    gt_pos, gt_val = _gt(ent, len(names))
    ep = Episode(
        task="synthetic",
        entity_names=names,
        entity_classes=np.arange(len(names)),
        positions=gt_pos,
        valid=gt_val,
        labels=np.zeros(len(frames), np.int8),
        image_size=frames.shape[1:3],
        fps=15,
    )
    c = compare_episode(OpenCVTracker().track(frames, boxes, found), ep)
    assert np.nanmedian(c.errors) < 1.0 and c.switches.sum() == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"method": "kcf"}, "method"),
        ({"centroid": "top"}, "centroid"),
        ({"bins": 12}, "bins"),
        ({"threshold": 1.5}, "threshold"),
    ],
)
def test_bad_options(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        OpenCVTracker(**kwargs)


def test_bad_inputs(scene) -> None:
    frames, _, _, boxes, _ = scene
    with pytest.raises(ConfigError, match="non-finite"):
        OpenCVTracker().track(frames, np.full_like(boxes, np.nan))
    with pytest.raises(ConfigError, match=r"\(T, H, W, 3\)"):
        OpenCVTracker().track(frames[..., 0], boxes)
