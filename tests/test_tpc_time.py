"""Timing-aware TPC (``tpc-time``, issue #17): the detector contract, the open-ended DTW and the
aligned distances against a brute-force loop, and the timing failure TPC cannot see."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import with_gaps

from watchdog.core.errors import ConfigError
from watchdog.detectors import kernels as K
from watchdog.detectors.base import check_detector
from watchdog.detectors.registry import load_detector, make_detector
from watchdog.detectors.tpc import TPCProjection
from watchdog.detectors.tpc_time import TPCTime


@pytest.mark.parametrize(
    "det",
    [TPCTime(), TPCTime(frame="scene"), TPCTime(decay=0.0, max_step=1, phase_bins=4)],
    ids=repr,
)
def test_check_detector(det, toy_data, tmp_path):
    nom, fail = toy_data
    check_detector(
        det, nom[:8], test_episodes=[fail[0], with_gaps(fail[1]), nom[9]], tmp_dir=tmp_path
    )


def test_registry_preset_and_round_trip(toy_data, tmp_path):
    nom, _ = toy_data
    det = make_detector("tpc-time", preset="scene")
    assert isinstance(det, TPCTime) and det.frame == "scene"
    det.fit(nom[:5]).save(tmp_path / "m")
    loaded = load_detector(tmp_path / "m")
    assert isinstance(loaded, TPCTime) and loaded.get_params() == det.get_params()
    np.testing.assert_array_equal(loaded.score(nom[6]), det.score(nom[6]))
    np.testing.assert_array_equal(loaded.entity_scores(nom[6]), det.entity_scores(nom[6]))


@pytest.mark.parametrize(
    "det, match",
    [
        (TPCTime(decay=1.0), "decay"),
        (TPCTime(max_step=0), "max_step"),
        (TPCTime(frame="world"), "frame"),
        (TPCTime(eps=0.0), "eps"),
        (TPCTime(phase_bins=0), "phase_bins"),
    ],
)
def test_bad_params_raise(det, match, toy_data):
    with pytest.raises(ConfigError, match=match):
        det.fit(toy_data[0][:4])


def test_needs_two_experts(toy_data):
    with pytest.raises(ConfigError, match="at least 2"):
        TPCTime().fit(toy_data[0][:1])


def _brute_distances(experts, x, v, max_step, exclude=None, bins=1):
    """r_c(t) by plain loops: full open-ended DTW table per expert, argmin of each row; and the
    progress bin of the expert step that gives the minimum."""
    T, C = v.shape
    out = np.full((T, C), np.nan)
    out_bin = np.zeros((T, C), dtype=int)
    D = []
    for ex, ev in experts:
        Tk = len(ev)
        cost = np.zeros((T, Tk))
        for t in range(T):
            for j in range(Tk):
                both = [c for c in range(C) if v[t, c] and ev[j, c]]
                if both:
                    cost[t, j] = np.mean([np.linalg.norm(x[t, c] - ex[j, c]) for c in both])
        Dk = np.full((T, Tk), np.inf)
        for t in range(T):
            for j in range(Tk):
                prev = [
                    (0.0 if j - s == 0 else np.inf) if t == 0 else Dk[t - 1, j - s]
                    for s in range(max_step + 1)
                    if j - s >= 0
                ]
                Dk[t, j] = cost[t, j] + min(prev)
        D.append(Dk)
    for t in range(T):
        for c in range(C):
            if not v[t, c]:
                continue
            best, best_bin = np.inf, 0
            for k, (ex, ev) in enumerate(experts):
                j = int(np.argmin(D[k][t]))
                if k != exclude and ev[j, c]:
                    d = float(np.linalg.norm(x[t, c] - ex[j, c]))
                    if d < best:
                        best, best_bin = d, min(int(j / max(len(ev) - 1, 1) * bins), bins - 1)
            if np.isfinite(best):
                out[t, c], out_bin[t, c] = best, best_bin
    return out, out_bin


@pytest.mark.parametrize("frame, max_step, bins", [("image", 2, 1), ("scene", 1, 3)])
def test_matches_brute_force(frame, max_step, bins, toy_data):
    """μ, σ (leave-one-out, per progress bin), the DTW alignment, d̂ and the exponential
    average by loops."""
    nom, fail = toy_data
    experts = [with_gaps(e, seed=10 + i) for i, e in enumerate(nom[:4])]
    decay = 0.7
    det = TPCTime(decay=decay, max_step=max_step, frame=frame, phase_bins=bins).fit(experts)
    framed = [(K.to_frame(e.normalized_positions, e.valid, frame), e.valid) for e in experts]
    parts = [
        _brute_distances(framed, f, v, max_step, exclude=k, bins=bins)
        for k, (f, v) in enumerate(framed)
    ]
    loo = np.concatenate([p[0] for p in parts])
    loo_bin = np.concatenate([p[1] for p in parts])
    assert det.mu_.shape == (loo.shape[1], bins)
    for c in range(loo.shape[1]):
        ok = np.isfinite(loo[:, c])
        for b in range(bins):
            sel = ok & (loo_bin[:, c] == b)
            assert sel.sum() >= 2  # every bin is populated here: no global fallback
            assert det.mu_[c, b] == pytest.approx(loo[sel, c].mean(), rel=1e-9)
            assert det.sigma_[c, b] == pytest.approx(loo[sel, c].std(), rel=1e-9)
    ep = with_gaps(fail[2], seed=4)
    framed_ep = K.to_frame(ep.normalized_positions, ep.valid, frame)
    r, rb = _brute_distances(framed, framed_ep, ep.valid, max_step, bins=bins)
    num, den = np.zeros(ep.C), np.zeros(ep.C)
    want = np.zeros((ep.T, ep.C))
    for t in range(ep.T):
        for c in range(ep.C):
            if np.isfinite(r[t, c]):
                b = rb[t, c]
                dhat = abs(r[t, c] - det.mu_[c, b]) / (det.sigma_[c, b] + det.eps)
                num[c], den[c] = decay * num[c] + dhat, decay * den[c] + 1
            want[t, c] = num[c] / den[c] if den[c] > 0 else 0.0
    np.testing.assert_allclose(det.entity_scores(ep), want, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(det.score(ep), want.sum(1), rtol=1e-9, atol=1e-12)


def _frozen(ep, c, t0):
    """Entity c stops at step t0 and never moves again (a missed pick: it stays where it lies)."""
    pos = ep.positions.copy()
    pos[t0:, c] = pos[t0, c]
    return ep.replace(positions=pos, episode_id=f"{ep.episode_id}-frozen{c}")


def _paused(ep, t0, n):
    """The whole scene pauses for n steps at t0 (benign: slower, same motion)."""
    idx = np.r_[np.arange(t0), np.full(n, t0), np.arange(t0, ep.T)]
    return ep.replace(
        positions=ep.positions[idx],
        valid=ep.valid[idx],
        labels=ep.labels[idx],
        episode_id=f"{ep.episode_id}-paused",
    )


def test_sees_the_object_that_never_moves_where_projection_does_not(toy_data):
    """An object left at its start point lies on every expert polyline (TPC's projection is
    timing-free), but at the progress where the experts carry it, it is far from them."""
    nom, _ = toy_data
    proj, timed = TPCProjection().fit(nom[:8]), TPCTime().fit(nom[:8])
    peak_p = max(proj.score(e).max() for e in nom[8:])
    peak_t = max(timed.score(e).max() for e in nom[8:])
    b = nom[0].entity_names.index("b")
    frozen = [_frozen(e, b, 0) for e in nom[8:]]
    assert all(proj.score(e).max() <= 1.2 * peak_p for e in frozen)
    assert all(timed.score(e).max() > 1.5 * peak_t for e in frozen)
    # ... and, of the objects, it names the one that did not move (the alignment may also
    # blame the gripper for going where b is not; evaluate leaves end effectors unranked).
    a = nom[0].entity_names.index("a")
    for e in frozen:
        s = timed.entity_scores(e)
        t = int(np.argmax(s.sum(1)))
        assert s[t, b] > s[t, a]


def test_a_pause_is_not_a_failure(toy_data):
    """A benign pause only holds the alignment (the expert may advance 0 steps)."""
    nom, _ = toy_data
    det = TPCTime().fit(nom[:8])
    peak = max(det.score(e).max() for e in nom[8:])
    for e in nom[8:]:
        assert det.score(_paused(e, e.T // 2, 15)).max() <= 1.1 * peak


def test_scene_frame_cancels_a_workspace_shift(toy_data):
    nom, fail = toy_data
    ep = fail[3]
    shifted = ep.replace(positions=ep.positions + np.array([9.0, -6.0]))
    scene = TPCTime(frame="scene").fit(nom[:6])
    np.testing.assert_allclose(scene.score(shifted), scene.score(ep), rtol=1e-6, atol=1e-6)
    image = TPCTime().fit(nom[:6])
    assert not np.allclose(image.score(shifted), image.score(ep))


def test_objects_frame_contract(toy_data, tmp_path):
    nom, fail = toy_data
    det = make_detector("tpc-time", preset="objects")
    assert det.frame == "objects"
    check_detector(det, nom[:6], test_episodes=[with_gaps(fail[1]), nom[9]], tmp_dir=tmp_path)
