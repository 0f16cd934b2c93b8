"""AP-RMS, AP-Fréchet and Soft-DTW (paper C.2) in causal form: the detector contract and the
per-step scores against independent references (similaritymeasures, tslearn)."""

from __future__ import annotations

import numpy as np
import pytest
import similaritymeasures
from conftest import with_gaps
from tslearn.metrics import soft_dtw as tslearn_soft_dtw

from watchdog.core.errors import ConfigError
from watchdog.detectors import kernels as K
from watchdog.detectors.base import check_detector
from watchdog.detectors.registry import make_detector
from watchdog.detectors.trajectory import APRMS, APFrechet, SoftDTW


def emitted_points(det, ep):
    """Per entity, the resampled points and the step each was emitted at (module docstring)."""
    x = K.to_frame(ep.normalized_positions, ep.valid, det.frame)
    keep = K.static_filter(x, ep.valid, det.static_eps)
    out = []
    for c in range(ep.C):
        r = K.ArcLengthResampler(det.spacing_[c])
        pts, steps = [], []
        for t in np.flatnonzero(keep[:, c]):
            new = r.push(x[t, c])
            pts += list(new)
            steps += [t] * len(new)
        out.append((np.array(pts).reshape(-1, 2), np.array(steps, dtype=int)))
    return out


@pytest.mark.parametrize(
    "det",
    [APRMS(), APFrechet(), SoftDTW(), APRMS(frame="scene"), SoftDTW(max_len=20)],
    ids=repr,
)
def test_check_detector(det, toy_data, tmp_path):
    nom, fail = toy_data
    check_detector(
        det, nom[:6], test_episodes=[fail[0], with_gaps(fail[1]), nom[9]], tmp_dir=tmp_path
    )


def test_names_and_registry():
    assert (APRMS.name, APFrechet.name, SoftDTW.name) == ("ap-rms", "ap-frechet", "soft-dtw")
    assert isinstance(make_detector("ap-frechet"), APFrechet)
    assert make_detector("soft-dtw", preset="scene").frame == "scene"


@pytest.mark.parametrize(
    "det, match",
    [
        (APRMS(n_resample=1), "n_resample"),
        (APFrechet(frame="world"), "frame"),
        (SoftDTW(gamma=0.0), "gamma"),
    ],
)
def test_bad_params_raise(det, match, toy_data):
    with pytest.raises(ConfigError, match=match):
        det.fit(toy_data[0][:4])


def test_ap_rms_of_its_own_expert_is_zero(toy_data):
    """One expert, scored on itself: its causal resampling is its Eq. 11 resampling."""
    ep = toy_data[0][0]
    det = APRMS(n_resample=50).fit([ep])
    assert np.abs(det.score(ep)).max() < 1e-9
    assert det.score(toy_data[1][0]).max() > 0.01


def test_ap_rms_matches_formula(toy_data):
    nom, fail = toy_data
    det = APRMS(n_resample=40).fit(nom[:5])
    ep = with_gaps(fail[2], seed=4)
    dstar = np.zeros((ep.T, ep.C))
    for c, (pts, steps) in enumerate(emitted_points(det, ep)):
        E = det.experts_[c]  # (K, n, 2)
        for t in range(ep.T):
            n = int((steps <= t).sum())
            if n == 0:
                continue
            ref = K.pad_last(list(E), max(n, E.shape[1]))[:, :n]  # expert prefix, padded
            rms = np.sqrt(((pts[:n][None] - ref) ** 2).sum(-1).mean(-1))  # Eq. 12
            dstar[t, c] = rms.min()  # Eq. 13
    expect = (np.cumsum(dstar, axis=0) / np.arange(1, ep.T + 1)[:, None]).sum(1)  # Eq. 14
    np.testing.assert_allclose(det.score(ep), expect, rtol=1e-9, atol=1e-12)


def test_ap_frechet_matches_similaritymeasures(toy_data):
    nom, fail = toy_data
    det = APFrechet(n_resample=30).fit(nom[:4])
    ep = fail[0]
    # μ, σ: leave-one-out nearest full-length Fréchet distance among resampled experts.
    for c in range(ep.C):
        E = det.experts_[c]
        near = [
            min(similaritymeasures.frechet_dist(E[q], E[k]) for k in range(len(E)) if k != q)
            for q in range(len(E))
        ]
        assert det.mu_[c] == pytest.approx(np.mean(near), rel=1e-9)
        assert det.sigma_[c] == pytest.approx(np.std(near), rel=1e-9)
    score = det.score(ep)
    seqs = emitted_points(det, ep)
    for t in (ep.onset_step, ep.T // 2, ep.T - 1):
        total = 0.0
        for c, (pts, steps) in enumerate(seqs):
            n = int((steps <= t).sum())
            if n == 0:
                continue
            E = det.experts_[c]
            d = min(similaritymeasures.frechet_dist(pts[:n], E[k, :n]) for k in range(len(E)))
            total += (d - det.mu_[c]) / (det.sigma_[c] + det.eps)  # Eq. 16-17
        assert score[t] == pytest.approx(total, rel=1e-9, abs=1e-9)


def test_soft_dtw_matches_tslearn(toy_data):
    nom, fail = toy_data
    det = SoftDTW(gamma=1e-3, max_len=25, max_stat_experts=3).fit(nom[:3])
    ep = fail[1]
    s = det.stride_
    assert s > 1
    x = ep.normalized_positions
    score = det.score(ep)
    for t in (ep.onset_step, ep.T - 1):
        total = 0.0
        for c in range(ep.C):
            P = x[: t + 1 : s, c]  # the sampled prefix (all valid in toy data)
            best = min(
                tslearn_soft_dtw(P, det.experts_[c, k, :j], gamma=det.gamma)
                for k in range(3)
                for j in range(1, det.lengths_[c, k] + 1)
            )  # Eq. 20, open end over expert prefixes
            i = min(len(P) - 1, det.mu_.shape[1] - 1)
            total += abs(best - det.mu_[c, i]) / (det.sigma_[c, i] + det.eps)  # Eq. 21
        assert score[t] == pytest.approx(total, rel=1e-6, abs=1e-6)
    held = np.arange(ep.T) % s != 0  # between sampled steps the score is held
    held[0] = False
    np.testing.assert_array_equal(score[held], score[np.flatnonzero(held) - 1])


@pytest.mark.parametrize("det", [APRMS(), APFrechet(n_resample=30), SoftDTW()], ids=repr)
def test_invalid_steps_are_masked(det, toy_data):
    nom, fail = toy_data
    det.fit(nom[:4])
    ep = with_gaps(fail[0], seed=5)
    pos = ep.positions.copy()
    pos[~ep.valid] = np.random.default_rng(6).uniform(0, 128, size=(int((~ep.valid).sum()), 2))
    np.testing.assert_array_equal(det.score(ep.replace(positions=pos)), det.score(ep))


@pytest.mark.parametrize("det", [APRMS(), APFrechet(n_resample=30), SoftDTW()], ids=repr)
def test_failures_score_higher_than_nominal(det, toy_data):
    nom, fail = toy_data
    det.fit(nom[:8])
    s_nom = np.concatenate([det.score(e) for e in nom[8:]])
    s_fail = np.concatenate([det.score(e)[e.labels == 1] for e in fail])
    assert np.median(s_fail) > np.median(s_nom)
