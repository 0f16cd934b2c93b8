"""Fusion detector (issue 16, item 3): contract, hand-computed standardisation, persistence,
spec parsing and one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from watchdog.core.errors import ConfigError, DatasetError, UnknownNameError
from watchdog.detectors.base import check_detector
from watchdog.detectors.fusion import (
    FusionDetector,
    fold_indices,
    out_of_fold_scores,
    parse_detector_spec,
    parse_fusion_preset,
    reference_scores,
)
from watchdog.detectors.registry import load_detector, make_detector
from watchdog.evaluation.benchmark import parse_detector
from watchdog.evaluation.pipeline import calibrate
from watchdog.online.monitor import OnlineMonitor


@pytest.fixture(scope="module")
def data(toy_data):
    nom, fail = toy_data
    return nom[:8], nom[8:] + fail


@pytest.mark.parametrize("combine", ["max", "sum"])
def test_check_detector(combine, data, tmp_path):
    train, test = data
    check_detector(
        make_detector("fuse", members=["tpc", "ap-rms"], combine=combine),
        train,
        test_episodes=test,
        tmp_dir=tmp_path,
    )


def _by_hand(specs, train, n_folds, q=0.9):
    """Independent re-computation: per member, OOF traces over interleaved folds, then
    μ = median of OOF steps and σ = q-quantile of OOF episode maxima − μ."""
    out = []
    for spec in specs:
        name, _, preset = spec.partition(":")
        oof = {}
        for k in range(n_folds):
            held = [i for i in range(len(train)) if i % n_folds == k]
            det = make_detector(name, preset=preset or None)
            det.fit([ep for i, ep in enumerate(train) if i not in held])
            oof.update({i: det.score(train[i]) for i in held})
        steps = np.concatenate([oof[i] for i in range(len(train))])
        mu = np.median(steps)
        sigma = np.quantile([oof[i].max() for i in range(len(train))], q) - mu
        full = make_detector(name, preset=preset or None).fit(train)
        out.append((full, mu, sigma))
    return out


def test_max_and_sum_match_a_hand_computation(data):
    train, test = data
    specs = ["tpc:scene", "ap-rms"]
    hand = _by_hand(specs, train, 3)
    fmax = make_detector("fuse", members=specs, combine="max", n_folds=3).fit(train)
    fsum = make_detector("fuse", members=specs, combine="sum", n_folds=3).fit(train)
    np.testing.assert_allclose(fmax.location_, [h[1] for h in hand], rtol=1e-12)
    np.testing.assert_allclose(fmax.scale_, [h[2] for h in hand], rtol=1e-12)
    for ep in test[:4]:
        z = np.stack([(det.score(ep) - mu) / sigma for det, mu, sigma in hand])  # (2, T)
        np.testing.assert_allclose(fmax.score(ep), z.max(0), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(fsum.score(ep), z.sum(0), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(fmax.member_scores(ep), z, rtol=1e-10, atol=1e-12)


def test_out_of_fold_scores_use_models_that_never_saw_the_episode(data):
    train, _ = data
    det = make_detector("tpc")
    oof = out_of_fold_scores(det, train, n_folds=4)
    assert not det.is_fitted  # the given detector is left alone
    assert [f.tolist() for f in fold_indices(8, 4)] == [[0, 4], [1, 5], [2, 6], [3, 7]]
    other = make_detector("tpc").fit([ep for i, ep in enumerate(train) if i % 4 != 1])
    np.testing.assert_array_equal(oof[5], other.score(train[5]))
    # in-sample TPC is optimistic (the episode is its own nearest expert); OOF is not
    insample = make_detector("tpc").fit(train)
    assert np.mean([o.mean() for o in oof]) > np.mean([insample.score(ep).mean() for ep in train])
    with pytest.raises(ConfigError, match="n_folds must be an integer >= 2"):
        out_of_fold_scores(det, train, n_folds=1)
    with pytest.raises(ConfigError, match="need at least 9 episodes, got 8"):
        out_of_fold_scores(det, train, n_folds=9)


def test_reference_scores_reuse_the_fusion_oof(data):
    train, _ = data
    fuse = make_detector("fuse", members=["tpc", "ap-rms"]).fit(train)
    ref = reference_scores(fuse, train)
    assert len(ref) == len(train) and all(
        r.shape == (ep.T,) for r, ep in zip(ref, train, strict=True)
    )
    assert ref is not fuse.oof_scores_ and all(
        a is b for a, b in zip(ref, fuse.oof_scores_, strict=True)
    )
    # they are the members' out-of-fold traces, standardised and combined; each member's
    # OOF episode maxima have their 90 % quantile at z = 1 (the scale's definition)
    members = [out_of_fold_scores(make_detector(n), train, 3) for n in ("tpc", "ap-rms")]
    for r, (a, b) in zip(ref, zip(*members, strict=True), strict=True):
        z = (np.stack([a, b]) - fuse.location_[:, None]) / fuse.scale_[:, None]
        np.testing.assert_allclose(r, z.max(0), rtol=1e-12)
    for m, oof in enumerate(members):
        peaks = [(o.max() - fuse.location_[m]) / fuse.scale_[m] for o in oof]
        assert np.quantile(peaks, 0.9) == pytest.approx(1.0)


def test_save_load_members_in_subdirectories(data, tmp_path):
    train, test = data
    fuse = make_detector("fuse", preset="tpc:scene+ap-rms@sum").fit(train)
    fuse.save(tmp_path / "m")
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == [
        "arrays.npz",
        "detector.json",
        "member_0",
        "member_1",
    ]
    header = json.loads((tmp_path / "m" / "detector.json").read_text())
    assert header["params"]["members"] == ["tpc:scene", "ap-rms"]
    assert header["params"]["combine"] == "sum"
    assert (
        json.loads((tmp_path / "m" / "member_1" / "detector.json").read_text())["name"] == "ap-rms"
    )
    loaded = load_detector(tmp_path / "m")
    assert isinstance(loaded, FusionDetector) and loaded.members_[0].frame == "scene"
    for ep in test[:3]:
        np.testing.assert_array_equal(loaded.score(ep), fuse.score(ep))
    for a, b in zip(reference_scores(loaded, train), fuse.oof_scores_, strict=True):
        np.testing.assert_array_equal(a, b)  # the band's reference survives the round trip
    # a member directory that holds another detector is refused in one line
    make_detector("tpc").fit(train).save(tmp_path / "m" / "member_1")
    with pytest.raises(
        DatasetError, match=r"member_1: holds detector 'tpc', but member 1 is 'ap-rms'"
    ):
        load_detector(tmp_path / "m")


def test_stream_and_online_monitor_equal_batch(data):
    train, test = data
    fuse = make_detector("fuse", members=["tpc", "tpc-corr"], combine="max").fit(train)
    cal = calibrate(fuse, train, alpha=0.2)
    mon = OnlineMonitor(fuse, cal)
    for ep in test[:3]:
        log = mon.run(ep)
        np.testing.assert_allclose(log.scores, fuse.score(ep), rtol=1e-9, atol=1e-9)


def test_spec_parsing():
    spec = "fuse:tpc:scene+gnnt:cpu+logpzo"
    assert parse_detector_spec(spec) == ("fuse", "tpc:scene+gnnt:cpu+logpzo")
    assert parse_detector(spec) == parse_detector_spec(spec)  # the benchmark's split agrees
    assert parse_detector_spec("tpc:scene") == ("tpc", "scene")
    assert parse_detector_spec("tpc") == ("tpc", None)
    assert parse_fusion_preset("tpc:scene+logpzo@sum") == (["tpc:scene", "logpzo"], "sum")
    det = make_detector("fuse", preset="tpc:scene+gnnt:cpu+logpzo")
    assert det.members == ["tpc:scene", "gnnt:cpu", "logpzo"] and det.combine == "max"
    assert make_detector("fuse", preset="tpc@sum", n_folds=4).get_params()["n_folds"] == 4


@pytest.mark.parametrize(
    "preset, err, match",
    [
        (
            "tpc+nope",
            UnknownNameError,
            "fuse: unknown member detector 'nope' in 'nope'; known: tpc",
        ),
        ("tpc+fuse:tpc", ConfigError, "is itself a fusion"),
        ("tpc@avg", ConfigError, "unknown combination 'avg'"),
        ("tpc:scene:x", ConfigError, "must be 'name' or 'name:preset'"),
        ("tpc++ap-rms", ConfigError, "a member must be a detector name"),
    ],
)
def test_bad_specs_give_one_line_errors(preset, err, match):
    with pytest.raises(err, match=match) as e:
        make_detector("fuse", preset=preset)
    assert "\n" not in str(e.value)
    with pytest.raises(err, match=match):
        parse_detector_spec(f"fuse:{preset}")


@pytest.mark.parametrize(
    "params, err, match",
    [
        (dict(members=["nope"]), UnknownNameError, "unknown member detector 'nope'"),
        (dict(members=[]), ConfigError, "members is empty"),
        (dict(members=["tpc", "tpc"]), ConfigError, "duplicate members"),
        (dict(members=["tpc:nope"]), UnknownNameError, "unknown preset 'nope'"),
        (dict(combine="avg"), ConfigError, "combine.* must be one of"),
        (dict(n_folds=1), ConfigError, "n_folds must be an integer >= 2"),
        (dict(n_folds=20), ConfigError, "n_folds=20 needs at least 20 training episodes, got 8"),
        (dict(member_params={"gnnt": {}}), ConfigError, "member_params for \\['gnnt'\\]"),
        (dict(peak_quantile=1.0), ConfigError, "peak_quantile must be in"),
    ],
)
def test_bad_params_fail_at_fit_in_one_line(params, err, match, data):
    train, _ = data
    with pytest.raises(err, match=match) as e:
        make_detector("fuse", **params).fit(train)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("combine", ["max", "sum"])
def test_entity_scores_through_the_members(combine, data):
    """Members' rows, standardised as the fused score: (a_m - μ_m / C) / σ_m, taken from the
    member that sets the max (or summed); with summing members the rows sum to the score."""
    train, test = data
    fused = make_detector("fuse", members=["tpc", "ap-rms"], combine=combine).fit(train)
    for ep in test[:3] + test[-2:]:
        za = np.stack(
            [
                (m.entity_scores(ep) - mu / ep.C) / sd
                for m, mu, sd in zip(fused.members_, fused.location_, fused.scale_, strict=True)
            ]
        )  # (M, T, C)
        z = fused.member_scores(ep)
        want = za.sum(0) if combine == "sum" else za[z.argmax(0), np.arange(ep.T)]
        got = fused.entity_scores(ep)
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(got.sum(1), fused.score(ep), rtol=1e-9, atol=1e-9)


def test_fusion_attributes_only_when_every_member_does(data):
    from watchdog.core.errors import NotAvailableError

    train, test = data
    assert make_detector("fuse", members=["tpc", "ap-rms"]).can_attribute()
    mixed = make_detector(
        "fuse", members=["tpc", "lopo:tiny"], member_params={"lopo:tiny": {"progress": False}}
    )
    assert not mixed.can_attribute()
    with pytest.raises(NotAvailableError):
        mixed.fit(train).entity_scores(test[0])
