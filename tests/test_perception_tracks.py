"""Shared B.1 fill rule, mask centroids, box checks, oracle backends, compare metrics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import watchdog
from watchdog.core.episode import forward_fill
from watchdog.core.errors import ConfigError, UnknownNameError
from watchdog.evaluation.tracking import compare_episode, identity_switches, select, summarise
from watchdog.perception import (
    OracleInitialiser,
    OracleTracker,
    fill_tracks,
    make_initialiser,
    make_tracker,
    mask_centroids,
)
from watchdog.perception.synthetic import moving_shapes
from watchdog.perception.tracks import check_boxes, entity_masks, finalize, interpolate_gaps


def test_import_watchdog_stays_light() -> None:
    import subprocess
    import sys

    code = (
        "import sys, watchdog, watchdog.perception, watchdog.cli.track;"
        "bad=[m for m in ('torch','transformers','sam2','cv2','mujoco') if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert watchdog.__version__


def test_fill_tracks_is_causal_and_interpolation_is_offline() -> None:
    raw = np.full((7, 1, 2), np.nan)
    valid = np.array([0, 1, 1, 0, 0, 1, 0], bool)[:, None]
    raw[1, 0] = (10, 0)
    raw[2, 0] = (12, 4)
    raw[5, 0] = (18, 10)
    ff = fill_tracks(raw, valid)
    # leading gap: the zero placeholder (no look-ahead); gaps: last valid held
    np.testing.assert_allclose(ff[:, 0, 0], [0, 10, 12, 12, 12, 18, 18])
    np.testing.assert_allclose(ff[:, 0, 1], [0, 0, 4, 4, 4, 10, 10])
    np.testing.assert_array_equal(ff, forward_fill(raw, valid))  # the one rule
    it = interpolate_gaps(raw, valid)  # offline, for plots: first valid, straight line, last
    np.testing.assert_allclose(it[:, 0, 0], [10, 10, 12, 14, 16, 18, 18])
    np.testing.assert_allclose(it[:, 0, 1], [0, 0, 4, 6, 8, 10, 10])


def test_fill_tracks_never_valid_is_zero() -> None:
    out = fill_tracks(np.full((3, 2, 2), np.nan), np.zeros((3, 2), bool))
    assert np.all(out == 0)
    assert np.all(interpolate_gaps(np.full((3, 2, 2), np.nan), np.zeros((3, 2), bool)) == 0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.booleans(), min_size=2, max_size=30), st.integers(0, 2**16))
def test_fill_tracks_properties(mask: list[bool], seed: int) -> None:
    valid = np.array(mask)[:, None]
    raw = np.random.default_rng(seed).normal(size=(len(mask), 1, 2)) * 50
    raw[~valid[:, 0]] = np.nan
    out = fill_tracks(raw, valid)
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out[valid[:, 0]], raw[valid[:, 0]])
    for t in range(1, len(mask) + 1):  # causal: a prefix's fill is the fill's prefix
        np.testing.assert_array_equal(fill_tracks(raw[:t], valid[:t]), out[:t])
    first = int(np.argmax(valid[:, 0])) if valid.any() else len(mask)
    assert np.all(out[:first] == 0)  # placeholder before the first valid step
    it = interpolate_gaps(raw, valid)
    np.testing.assert_array_equal(it[valid[:, 0]], raw[valid[:, 0]])
    if valid.any():  # the offline fill stays inside the range of the valid centroids
        idx = np.flatnonzero(valid[:, 0])
        lo = np.minimum.reduce([raw[i, 0] for i in idx])
        hi = np.maximum.reduce([raw[i, 0] for i in idx])
        assert (it[:, 0] >= lo - 1e-9).all() and (it[:, 0] <= hi + 1e-9).all()


def test_trackers_default_to_the_causal_fill() -> None:
    frames, ent, _ = moving_shapes(T=12, size=(48, 48), n_objects=2, seed=1)
    ent = ent.copy()
    ent[3:6][ent[3:6] == 0] = -1  # entity 0 hidden over steps 3..5
    boxes = np.tile([0.0, 0.0, 2.0, 2.0], (3, 1))
    tr = OracleTracker(ent).track(frames, boxes)
    assert not tr.valid[3:6, 0].any()
    np.testing.assert_array_equal(tr.positions, forward_fill(tr.raw, tr.valid))
    off = OracleTracker(ent, interpolate=True).track(frames, boxes)  # explicit, offline only
    np.testing.assert_array_equal(off.positions, interpolate_gaps(tr.raw, tr.valid))


def test_finalize_marks_nan_as_invalid() -> None:
    raw = np.array([[[1.0, 2.0]], [[np.nan, np.nan]], [[3.0, 4.0]]])
    tr = finalize(raw, np.ones((3, 1), bool), backend="x", seconds_per_frame=0.0)
    assert tr.valid[:, 0].tolist() == [True, False, True]
    np.testing.assert_allclose(tr.positions[1, 0], [1, 2])  # held, not interpolated


def test_mask_centroids() -> None:
    m = np.zeros((2, 5, 6), bool)
    m[0, 1:3, 2:5] = True
    m[1, 0, 0] = True
    cent, counts, boxes = mask_centroids(m, min_pixels=2)
    np.testing.assert_allclose(cent[0], [3, 1.5])
    assert counts.tolist() == [6, 1] and np.isnan(cent[1]).all()
    np.testing.assert_allclose(boxes[0], [2, 1, 5, 3])


@pytest.mark.parametrize(
    ("boxes", "match"),
    [
        ([[0, 0, np.nan, 5]], "non-finite"),
        ([[5, 0, 5, 5]], "degenerate"),
        ([[500, 500, 600, 600]], "outside"),
        ([[0, 0, 5]], r"\(C, 4\)"),
    ],
)
def test_check_boxes_errors(boxes: list, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        check_boxes(boxes, (64, 64), names=["a"])


def test_check_boxes_absent_rows_may_be_nan() -> None:
    b, p = check_boxes([[1, 1, 5, 5], [np.nan] * 4], (16, 16), present=[True, False])
    assert p.tolist() == [True, False] and np.isnan(b[1]).all()


def test_oracle_backends_match_the_segmentation() -> None:
    frames, ent, names = moving_shapes(T=12, size=(64, 64), n_objects=2, seed=1)
    init = OracleInitialiser(ent[0], names).initialise(frames[0], "synthetic")
    assert init.found.all() and init.missing == []
    tr = OracleTracker(ent).track(frames, init.boxes, init.found)
    cent = np.stack([mask_centroids(entity_masks(e, len(names)), 4)[0] for e in ent])
    ok = np.isfinite(cent).all(-1)
    np.testing.assert_array_equal(tr.valid, ok)
    np.testing.assert_allclose(tr.positions[ok], cent[ok])
    assert tr.positions.shape == (12, 3, 2) and np.isfinite(tr.positions).all()


def test_registry_names() -> None:
    with pytest.raises(UnknownNameError, match="unknown tracker 'kcf'"):
        make_tracker("kcf")
    with pytest.raises(UnknownNameError, match="unknown initialiser 'yolo'"):
        make_initialiser("yolo")
    with pytest.raises(ConfigError, match="entity_images"):
        make_tracker("oracle", entity_images=np.zeros((3, 3)))


def test_identity_switches_counts_swaps() -> None:
    T = 10
    gt = np.zeros((T, 2, 2))
    gt[:, 0] = (10, 10)
    gt[:, 1] = (50, 50)
    gv = np.ones((T, 2), bool)
    tracks = gt.copy()
    tracks[5:, 0], tracks[5:, 1] = gt[5:, 1], gt[5:, 0]  # tracks swap at t = 5
    total, per, wrong = identity_switches(tracks, gv, gt, gv, gate_px=5)
    assert total == 2 and per.tolist() == [1, 1] and wrong.tolist() == [5, 5]
    assert identity_switches(gt, gv, gt, gv, 5)[0] == 0


def test_compare_and_summarise() -> None:
    from watchdog.core.episode import Episode

    T = 8
    pos = np.tile(np.array([[10.0, 10.0], [40.0, 40.0]]), (T, 1, 1))
    ep = Episode(
        task="t",
        entity_names=("a", "b"),
        entity_classes=np.array([0, 1]),
        positions=pos,
        valid=np.ones((T, 2), bool),
        labels=np.zeros(T, np.int8),
        image_size=(64, 64),
        fps=10,
        episode_id="e0",
    )
    est = pos + np.array([3.0, 4.0])
    c = compare_episode((est, np.ones((T, 2), bool)), ep, seconds_per_frame=0.01)
    s = summarise([c], ep.entity_names)
    assert s["median_px"] == pytest.approx(5.0) and s["p90_px"] == pytest.approx(5.0)
    assert s["identity_switches"] == 0 and s["validity_agreement"] == 1.0
    assert set(s["per_entity"]) == {"a", "b"}


def test_select_is_round_robin_over_modes() -> None:
    class E:
        def __init__(self, f: str) -> None:
            self.failure = f

    eps = [E("nominal")] * 5 + [E("drop")] * 5 + [E("swap")] * 5
    got = [e.failure for e in select(eps, 6)]  # type: ignore[arg-type]
    assert sorted(got) == ["drop", "drop", "nominal", "nominal", "swap", "swap"]


def test_identity_switches_keep_valid_correspondences() -> None:
    # a carried object next to the gripper: tracker noise makes the plain Hungarian optimum
    # swap the two at some steps, but each track stays within the gate of its own entity
    T = 20
    gt = np.zeros((T, 2, 2))
    gt[:, 0] = (100, 100)
    gt[:, 1] = (104, 100)
    gv = np.ones((T, 2), bool)
    tracks = gt.copy()
    tracks[::2, 0] += (3.5, 0)  # every other step track 0 sits nearer entity 1
    tracks[::2, 1] -= (3.5, 0)
    total, _, wrong = identity_switches(tracks, gv, gt, gv, gate_px=20)
    assert total == 0 and wrong.sum() == 0
