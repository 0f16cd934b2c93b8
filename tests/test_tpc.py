"""TPC (paper B.3) in causal form: the detector contract, the formulas against brute force, the
handling of invalid entities, invariances, and the relational behaviour on toy misplacements."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import with_gaps
from sklearn.metrics import average_precision_score

from watchdog.core.errors import ConfigError, UnknownNameError
from watchdog.detectors import kernels as K
from watchdog.detectors.base import check_detector
from watchdog.detectors.registry import load_detector, make_detector
from watchdog.detectors.tpc import TPC, TPCCorrelation, TPCProjection
from watchdog.detectors.trajectory import APRMS
from watchdog.testing.toy import toy_dataset


@pytest.mark.parametrize(
    "det",
    [TPC(), TPCProjection(), TPCCorrelation(), TPC(frame="scene"), TPCProjection(decay=0.0)],
    ids=repr,
)
def test_check_detector(det, toy_data, tmp_path):
    nom, fail = toy_data
    check_detector(
        det, nom[:8], test_episodes=[fail[0], with_gaps(fail[1]), nom[9]], tmp_dir=tmp_path
    )


def test_names_registry_and_presets(toy_data, tmp_path):
    nom, _ = toy_data
    assert (TPC.name, TPCProjection.name, TPCCorrelation.name) == ("tpc", "tpc-proj", "tpc-corr")
    det = make_detector("tpc", preset="scene")
    assert isinstance(det, TPC) and det.frame == "scene"
    det.fit(nom[:5]).save(tmp_path / "m")
    loaded = load_detector(tmp_path / "m")
    assert isinstance(loaded, TPC) and loaded.get_params() == det.get_params()
    np.testing.assert_array_equal(loaded.score(nom[6]), det.score(nom[6]))
    with pytest.raises(UnknownNameError, match="unknown preset"):
        TPC.from_preset("fast")


@pytest.mark.parametrize(
    "det, match",
    [
        (TPC(decay=1.0), "decay"),
        (TPC(corr_reg=0.0), "corr_reg"),
        (TPCProjection(frame="world"), "frame"),
    ],
)
def test_bad_params_raise(det, match, toy_data):
    with pytest.raises(ConfigError, match=match):
        det.fit(toy_data[0][:4])


def test_needs_two_experts(toy_data):
    with pytest.raises(ConfigError, match="at least 2"):
        TPC().fit(toy_data[0][:1])


@pytest.mark.parametrize("decay", [0.0, 0.7])
def test_projection_matches_brute_force(decay, toy_data):
    """Eq. 5-7 by brute force: LOO μ, σ, d̂ at kept steps, normalised exponential average."""
    nom, fail = toy_data
    experts, ep = nom[:6], with_gaps(fail[0], seed=3)
    eps_static = 0.015
    det = TPCProjection(decay=decay, static_eps=eps_static).fit(experts)

    def kept(e):
        x = e.normalized_positions
        return x, K.static_filter(x, e.valid, eps_static)

    polys = [[kept(e)[0][kept(e)[1][:, c], c] for e in experts] for c in range(ep.C)]
    for c in range(ep.C):  # leave-one-out statistics (Eq. 6's μ, σ)
        loo = np.concatenate(
            [
                K.point_polyline_distance(own, K.pad_last(polys[c][:k] + polys[c][k + 1 :])).min(1)
                for k, own in enumerate(polys[c])
            ]
        )
        assert det.mu_[c] == pytest.approx(loo.mean(), rel=1e-9)
        assert det.sigma_[c] == pytest.approx(loo.std(), rel=1e-9)
    x, keep = kept(ep)
    assert not keep[~ep.valid].any()
    expect = np.zeros(ep.T)
    num, den = np.zeros(ep.C), np.zeros(ep.C)
    for t in range(ep.T):
        for c in np.flatnonzero(keep[t]):
            d = K.point_polyline_distance(x[t, c][None], K.pad_last(polys[c])).min()
            dhat = abs(d - det.mu_[c]) / (det.sigma_[c] + det.eps)
            num[c], den[c] = decay * num[c] + dhat, decay * den[c] + 1
        expect[t] = sum(num[c] / den[c] for c in range(ep.C) if den[c] > 0)
    np.testing.assert_allclose(det.score(ep), expect, rtol=1e-9, atol=1e-9)


def test_correlation_part_matches_formula(toy_data):
    nom, fail = toy_data
    experts, ep = nom[:6], fail[1]
    reg = 1e-3
    det = TPCCorrelation(corr_reg=reg).fit(experts)
    T_ref = int(np.round(np.median([e.T for e in experts])))
    refs = []
    for e in experts:
        c = K.prefix_correlations(e.normalized_positions, e.valid, reg)
        tau = np.clip(np.round(np.arange(1, T_ref + 1) * e.T / T_ref).astype(int) - 1, 0, e.T - 1)
        refs.append(c[tau])
    ref = np.median(refs, axis=0)
    np.testing.assert_allclose(det.corr_ref_, ref)
    # Independent Pearson at the last step (all valid): regularised moments by hand.
    x = ep.normalized_positions
    m = x.mean(0)
    cov = np.einsum("tid,tjd->ijd", x - m, x - m) / ep.T
    var = np.einsum("tid,tid->id", x - m, x - m) / ep.T
    rho = cov / np.sqrt((var[:, None] + reg) * (var[None] + reg))
    C_inf = rho.mean(-1)
    iu = np.triu_indices(ep.C, 1)
    expect = np.abs(C_inf[iu] - ref[min(ep.T, T_ref) - 1][iu]).sum()
    assert det.score(ep)[-1] == pytest.approx(expect, rel=1e-9)


@pytest.mark.parametrize("det", [TPC(), TPC(frame="scene"), TPCCorrelation()], ids=repr)
def test_invalid_steps_are_masked(det, toy_data):
    """Positions at invalid (forward-filled) steps never change the score."""
    nom, fail = toy_data
    det.fit(nom[:6])
    ep = with_gaps(fail[0], seed=1)
    rng = np.random.default_rng(2)
    pos = ep.positions.copy()
    pos[~ep.valid] = rng.uniform(0, 128, size=(int((~ep.valid).sum()), 2))
    np.testing.assert_array_equal(det.score(ep.replace(positions=pos)), det.score(ep))


def test_invariances(toy_data):
    nom, fail = toy_data
    ep = fail[3]
    shifted = ep.replace(positions=ep.positions + np.array([9.0, -6.0]))
    corr = TPCCorrelation().fit(nom[:6])
    np.testing.assert_allclose(corr.score(shifted), corr.score(ep), atol=1e-9)
    scene = TPCProjection(frame="scene").fit(nom[:6])
    np.testing.assert_allclose(scene.score(shifted), scene.score(ep), rtol=1e-6, atol=1e-6)
    image = TPCProjection().fit(nom[:6])
    assert not np.allclose(image.score(shifted), image.score(ep))


@pytest.mark.parametrize("frame, ratio", [("image", 1.4), ("scene", 5.0)])
def test_failures_score_higher_than_nominal(frame, ratio, toy_data):
    nom, fail = toy_data
    det = TPC(frame=frame).fit(nom[:8])
    s_nom = np.concatenate([det.score(e) for e in nom[8:]])
    s_fail = np.concatenate([det.score(e)[e.labels == 1] for e in fail])
    assert np.median(s_fail) > ratio * np.median(s_nom)


def test_tpc_beats_ap_rms_on_toy_misplacements():
    """The issue's acceptance check: step-level AUPR on the toy misplacement task."""
    nom, fail = toy_dataset(30, 20, seed=1)
    test = nom[20:] + fail
    y = np.concatenate([e.labels for e in test])

    def aupr(det):
        det.fit(nom[:20])
        return average_precision_score(y, np.concatenate([det.score(e) for e in test]))

    a_tpc, a_rms = aupr(TPC()), aupr(APRMS())
    assert a_tpc > a_rms + 0.02
    assert aupr(TPC(frame="scene")) > a_tpc + 0.1


@pytest.mark.parametrize(
    "det", [TPC(), TPCProjection(), TPCCorrelation(), TPC(frame="scene")], ids=repr
)
def test_entity_scores_sum_to_score_and_split_pairs(det, toy_data):
    """Rows sum to S(t); the correlation part gives each entity half of its pairs (brute force)."""
    nom, fail = toy_data
    det.fit(nom[:6])
    for ep in (fail[0], with_gaps(fail[1]), nom[7]):
        e = det.entity_scores(ep)
        assert e.shape == (ep.T, ep.C) and (e >= 0).all()
        np.testing.assert_allclose(e.sum(1), det.score(ep), rtol=1e-12, atol=1e-12)
    if not det.use_correlation:
        return
    ep = fail[0]
    corr = K.prefix_correlations(ep.normalized_positions, ep.valid, det.corr_reg)
    ref = det.corr_ref_[np.minimum(np.arange(ep.T), len(det.corr_ref_) - 1)]
    want = np.zeros((ep.T, ep.C))
    for i in range(ep.C):
        for j in range(ep.C):
            if i != j:
                want[:, i] += 0.5 * np.abs(
                    corr[:, min(i, j), max(i, j)] - ref[:, min(i, j), max(i, j)]
                )
    proj = TPCProjection(**{k: getattr(det, k) for k in ("static_eps", "decay", "eps", "frame")})
    got = det.entity_scores(ep) - (proj.fit(nom[:6]).entity_scores(ep) if det.use_projection else 0)
    np.testing.assert_allclose(got, det.corr_weight * want, rtol=1e-9, atol=1e-12)


def test_entity_scores_point_at_the_misplaced_object(toy_data):
    """On toy misplacements the offset object outranks the other one at the first step past
    the nominal peak (the gripper, which carries both, is left out as in evaluate)."""
    from watchdog.core.entities import rank_entities
    from watchdog.testing.toy import toy_episode

    nom, _ = toy_data
    det = TPCProjection().fit(nom[:8])
    peak = max(det.score(ep).max() for ep in nom[8:])
    hits, n = 0, 0
    for i in range(12):
        obj = i % 2
        ang = 0.55 * i
        ep = toy_episode(777 + i, offset=(30 * np.cos(ang), 30 * np.sin(ang)), offset_object=obj)
        s = det.score(ep)
        if not (s > peak).any():
            continue
        t = int(np.argmax(s > peak))
        top = rank_entities(det.entity_scores(ep)[t], ep.entity_names, exclude=("gripper",))[0][0]
        hits, n = hits + (top == ep.entity_names[obj]), n + 1
    assert n >= 9 and hits >= 0.8 * n  # chance is 0.5


def test_objects_frame_moves_objects_only_and_streams(toy_data):
    """frame='objects': objects relative to the initial centroid of the objects valid there,
    the gripper untouched; SceneFrame step by step equals to_frame; TPC passes check_detector."""
    nom, fail = toy_data
    ep = with_gaps(fail[0], seed=5)
    ee = K.end_effector_mask(ep.entity_names)
    assert ee.tolist() == [n == "gripper" for n in ep.entity_names]
    x, v = ep.normalized_positions, ep.valid
    out = K.to_frame(x, v, "objects", ee)
    t0 = int(np.flatnonzero((v & ~ee).any(1))[0])
    origin = x[t0][v[t0] & ~ee].mean(0)
    np.testing.assert_array_equal(out[:, ee], x[:, ee])
    np.testing.assert_allclose(out[t0:, ~ee], x[t0:, ~ee] - origin)
    frame = K.SceneFrame("objects", ee)
    np.testing.assert_array_equal(np.stack([frame.push(x[t], v[t]) for t in range(ep.T)]), out)
    with pytest.raises(ValueError, match="end-effector"):
        K.SceneFrame("objects")
    # Shifting the objects only leaves the objects-frame projection unchanged.
    pos = ep.positions.copy()
    pos[:, ~ee] += np.array([6.0, -4.0])
    det = TPCProjection(frame="objects").fit(nom[:6])
    np.testing.assert_allclose(
        det.score(ep.replace(positions=pos)), det.score(ep), rtol=1e-6, atol=1e-6
    )
    check_detector(TPC(frame="objects"), nom[:6], test_episodes=[fail[1], nom[9]])


def test_trajectory_baselines_take_the_objects_frame(toy_data):
    """AP-RMS shares to_frame/SceneFrame: the objects frame passes the contract there too."""
    nom, fail = toy_data
    check_detector(APRMS(frame="objects"), nom[:6], test_episodes=[fail[0], nom[8]])


def test_leave_one_out_statistics_are_the_brute_force_ones_bit_for_bit(toy_data):
    """Eq. 6's μ, σ from the fit's index (box tree for the batch of leave-one-out queries) equal
    those of the brute-force definition over the same segments: every admissible segment tried,
    same order of points, so np.array_equal and not approx."""
    nom, _ = toy_data
    det = TPCProjection().fit(nom[:12])
    index = det._index
    assert index is not None
    pts, grp, own = [], [], []
    for k, e in enumerate(nom[:12]):
        x = e.normalized_positions
        keep = K.static_filter(x, e.valid, det.static_eps)
        for c in range(e.C):
            pts.append(x[keep[:, c], c])
            grp.append(np.full(int(keep[:, c].sum()), c))
            own.append(np.full(int(keep[:, c].sum()), k))
    p, g, o = np.concatenate(pts), np.concatenate(grp), np.concatenate(own)
    d = K.segment_distance(p[:, None], index.a[None], index.b[None])  # (M, S)
    bad = (index.group[None] != g[:, None]) | (index.owner[None] == o[:, None])
    loo = np.where(bad, np.inf, d).min(axis=1)
    assert index._boxes is not None  # the fit's batch took the box-tree path
    for c in range(nom[0].C):
        assert det.mu_[c] == loo[g == c].mean() and det.sigma_[c] == loo[g == c].std()
