from typing import ClassVar

import numpy as np
import pytest
from conftest import StepwiseNearestDetector

from watchdog.core.episode import forward_fill
from watchdog.core.errors import (
    CheckError,
    DatasetError,
    EntityMismatchError,
    NotAvailableError,
    NotFittedError,
)
from watchdog.detectors.base import CheckReport, check_detector, gap_variants, read_header
from watchdog.detectors.registry import detector_names, make_detector


class Masked(StepwiseNearestDetector):
    """The stepwise detector, averaging only over the entities valid at t (0 if none)."""

    name = "test-masked"

    def _score(self, episode):
        t = np.minimum(np.arange(episode.T), self.experts_.shape[1] - 1)
        d = np.linalg.norm(self.experts_[:, t] - episode.normalized_positions[None], axis=-1)
        v = episode.valid[None]  # (1, T, C)
        return self.scale * (np.where(v, d, 0).sum(-1) / np.maximum(v.sum(-1), 1)).min(0)


def test_good_detector_passes(toy_data, tmp_path):
    nom, fail = toy_data
    tests = fail + nom[8:]
    report = check_detector(Masked(), nom[:8], test_episodes=tests, tmp_dir=tmp_path)
    assert (report.episodes, report.gap_variants) == (len(tests), 3)  # every episode used
    assert check_detector(Masked(), nom[:8], test_episodes=tests, max_episodes=2).episodes == 2


def test_gap_variants(toy_data):
    nom, _ = toy_data
    lead, mid, never = gap_variants(nom[:2])
    assert mid.episode_id.startswith(nom[1].episode_id)  # the k-th variant from episode k % n
    a, b = lead.T // 3, mid.T // 3
    assert not lead.valid[:a, 0].any() and lead.valid[a:, 0].all()
    assert not mid.valid[b : 2 * mid.T // 3, 1].any() and mid.valid[:b, 1].all()
    assert not never.valid[:, 2].any()
    for ep in (lead, mid, never):  # the one causal rule: zeros before the first, then held
        np.testing.assert_array_equal(ep.positions, forward_fill(ep.positions, ep.valid))
    assert np.all(lead.positions[:a, 0] == 0) and np.all(never.positions[:, 2] == 0)
    held = mid.positions[b : 2 * mid.T // 3, 1]
    assert np.all(held == mid.positions[b - 1, 1])


def test_placeholder_reader_is_caught(toy_data):
    """The unmasked stepwise detector reads the positions at invalid steps: refused."""
    nom, fail = toy_data
    with pytest.raises(CheckError, match="positions at invalid steps"):
        check_detector(StepwiseNearestDetector(), nom[:6], test_episodes=fail[:1])


class BackFill(Masked):
    """Fills invalid steps from the first later valid value, as forward_fill once did."""

    name = "test-backfill"

    def _score(self, episode):
        pos, v = episode.positions.copy(), episode.valid
        for c in range(episode.C):
            idx = np.flatnonzero(v[:, c])
            if idx.size:
                nxt = idx[np.minimum(np.searchsorted(idx, np.arange(episode.T)), idx.size - 1)]
                pos[:, c] = pos[nxt, c]
        ep = episode.replace(positions=pos, valid=np.ones_like(v))
        return super()._score(ep)


class ValidityPeek(Masked):
    """Reads the validity of the next step (positions untouched)."""

    name = "test-validity-peek"

    def _score(self, episode):
        nxt = np.r_[episode.valid[1:].sum(-1), 0]
        return super()._score(episode) + 0.0 * nxt + (nxt == 0) * 1e-3


class Leaky(StepwiseNearestDetector):
    name = "test-leaky"

    def _score(self, episode):
        s = super()._score(episode)
        return s + s[-1]  # uses the last step: not causal


class Lengthy(StepwiseNearestDetector):
    name = "test-lengthy"

    def _score(self, episode):
        return super()._score(episode) * episode.T  # depends on the total length


class NoisyFit(StepwiseNearestDetector):
    name = "test-noisy"

    def _fit(self, episodes):
        super()._fit(episodes)
        self.experts_ = self.experts_ + np.random.default_rng().normal(size=self.experts_.shape)


class NoSelf(StepwiseNearestDetector):
    name = "test-noself"

    def fit(self, episodes):
        super().fit(episodes)
        return None


class NanScore(StepwiseNearestDetector):
    name = "test-nan"

    def _score(self, episode):
        s = super()._score(episode)
        s[0] = np.nan
        return s


@pytest.mark.parametrize(
    "cls, msg",
    [
        (Leaky, "prefix invariance"),
        (Lengthy, "prefix invariance"),
        (NoisyFit, "same seed"),
        (NoSelf, "did not return self"),
        (NanScore, "non-finite"),
        (BackFill, "not causal|prefix invariance"),
        (ValidityPeek, "not causal|prefix invariance"),
    ],
)
def test_broken_detectors_are_caught(toy_data, cls, msg):
    nom, fail = toy_data
    with pytest.raises(CheckError, match=msg):
        check_detector(cls(), nom[:6], test_episodes=fail)


def test_base_errors(toy_data, tmp_path):
    nom, _ = toy_data
    det = StepwiseNearestDetector()
    with pytest.raises(NotFittedError, match="not fitted"):
        det.score(nom[0])
    det.fit(nom)
    other = nom[0].replace(entity_names=("x", "y", "z"))
    with pytest.raises(EntityMismatchError, match="was fitted on 'toy_pick_place'"):
        det.score(other)
    det.save(tmp_path / "m")
    assert read_header(tmp_path / "m")["name"] == "test-stepwise"
    (tmp_path / "m" / "detector.json").write_text("{bad")
    with pytest.raises(DatasetError, match="invalid JSON"):
        StepwiseNearestDetector.load(tmp_path / "m")
    with pytest.raises(DatasetError, match="not a saved model"):
        StepwiseNearestDetector.load(tmp_path / "nothing")


TORCH = ("gnnt", "ae-recon", "logpzo", "lopo")


@pytest.mark.parametrize("name", [n for n in detector_names() if n != "fidel"])
def test_every_registered_track_detector_passes(name, toy_data):
    """Any detector added to the registry is checked on gap episodes too (FIDeL, which needs
    rendered videos, runs check_detector in tests/test_fidel.py)."""
    nom, fail = toy_data
    kw = dict(preset="tiny", progress=False) if name.startswith(TORCH) else {}
    report = check_detector(
        make_detector(name, **kw), nom[:5], test_episodes=fail, max_episodes=1, rtol=1e-5, atol=1e-6
    )
    assert report == CheckReport(episodes=1, gap_variants=3)


# ---------------------------------------------------------------- entity scores (issue #22)
class MaskedEntities(Masked):
    """Masked, attributing: entity c's share of the nearest expert's masked mean distance."""

    name = "test-masked-entities"
    supports_entity_scores = True

    def _entity_scores(self, episode):
        t = np.minimum(np.arange(episode.T), self.experts_.shape[1] - 1)
        d = np.linalg.norm(self.experts_[:, t] - episode.normalized_positions[None], axis=-1)
        v = episode.valid[None]
        per = np.where(v, d, 0) / np.maximum(v.sum(-1, keepdims=True), 1)  # (K, T, C)
        k = per.sum(-1).argmin(0)  # the nearest expert, as the score's min
        return self.scale * per[k, np.arange(episode.T)]


class EntityLeak(MaskedEntities):
    name = "test-entity-leak"

    def _entity_scores(self, episode):
        e = super()._entity_scores(episode)
        return e + e[-1:]  # the last step reaches every row: not causal


class EntityPeek(MaskedEntities):
    name = "test-entity-peek"

    def _entity_scores(self, episode):  # reads the fill placeholders
        return super()._entity_scores(episode) + 1e-3 * episode.positions[..., 0]


class EntityNaN(MaskedEntities):
    name = "test-entity-nan"

    def _entity_scores(self, episode):
        e = super()._entity_scores(episode)
        e[:, 0] = np.nan  # a placeholder left as NaN: rankings would fail on it
        return e


def test_attributing_detector_passes(toy_data, tmp_path):
    nom, fail = toy_data
    det = MaskedEntities()
    check_detector(det, nom[:6], test_episodes=fail[:2], tmp_dir=tmp_path)
    e = det.entity_scores(fail[0])
    np.testing.assert_allclose(e.sum(1), det.score(fail[0]), rtol=1e-12)


@pytest.mark.parametrize(
    "cls, msg",
    [
        (EntityLeak, "entity scores.*(prefix|causal)"),
        (EntityPeek, "entity scores.*invalid steps"),
        (EntityNaN, "non-finite entity scores"),
    ],
)
def test_broken_entity_scores_are_caught(toy_data, cls, msg):
    nom, fail = toy_data
    with pytest.raises(CheckError, match=msg):
        check_detector(cls(), nom[:6], test_episodes=fail[:2])


def test_non_attributing_detector_raises_not_available(toy_data):
    nom, _ = toy_data
    det = Masked().fit(nom[:4])
    assert not det.can_attribute()
    with pytest.raises(NotAvailableError, match="does not attribute"):
        det.entity_scores(nom[0])


#: Registered detectors without an attribution, each saying why in its docstring.
NOT_ATTRIBUTING = {"gnnt-flow", "lopo", "fidel"}


@pytest.mark.parametrize("name", detector_names())
def test_which_registered_detectors_attribute(name):
    kw = dict(preset="tiny") if name.startswith(TORCH) else {}
    assert make_detector(name, **kw).can_attribute() == (name not in NOT_ATTRIBUTING)


# ---------------------------------------------------------------------------- the protocol
class _PlainStream:
    def __init__(self, det, template):
        self.det, self.wh = det, np.array(template.image_size[::-1], float)

    def update(self, positions, valid):
        return float(self.det._step(np.asarray(positions) / self.wh, np.asarray(valid, bool)))


class PlainZScore:
    """A detector written against the ``Detector`` protocol alone (no BaseDetector): the
    largest per-entity z-score of the current normalised position over the valid entities
    (0 where none is valid); causal and placeholder-free by construction."""

    name: ClassVar[str] = "test-plain-z"

    def __init__(self, floor: float = 1e-3) -> None:
        self.floor = floor

    def get_params(self):
        return {"floor": self.floor}

    def set_params(self, **params):
        for k, v in params.items():
            setattr(self, k, v)
        return self

    def clone(self):
        return type(self)(**self.get_params())

    def fit(self, episodes):
        p = np.concatenate([ep.normalized_positions for ep in episodes])  # (ΣT, C, 2)
        v = np.concatenate([ep.valid for ep in episodes])[..., None]
        n = np.maximum(v.sum(0), 1)
        self.mean_ = np.where(v, p, 0).sum(0) / n
        var = np.where(v, (p - self.mean_) ** 2, 0).sum(0) / n
        self.std_ = np.maximum(np.sqrt(var), self.floor)
        ep = episodes[0]
        self.task_, self.entity_names_, self.image_size_ = ep.task, ep.entity_names, ep.image_size
        return self

    def _check(self, episode):
        if not hasattr(self, "task_"):
            raise NotFittedError(f"{self.name} is not fitted")
        if (episode.task, episode.entity_names) != (self.task_, self.entity_names_):
            raise EntityMismatchError(f"{episode.episode_id}: other task or entities")

    def _step(self, p, v):
        z = np.abs(p - self.mean_) / self.std_  # (..., C, 2)
        z = np.where(v[..., None], z, 0.0).max(-1)  # a placeholder is never read
        return np.where(v, z, -np.inf).max(-1, initial=-np.inf).clip(min=0.0)

    def score(self, episode):
        self._check(episode)
        return self._step(episode.normalized_positions, episode.valid)

    def stream(self, template):
        self._check(template)
        return _PlainStream(self, template)

    def can_attribute(self):
        return False

    def entity_scores(self, episode):
        raise NotAvailableError(f"{self.name} does not attribute")

    def save(self, path):
        import json
        from pathlib import Path

        Path(path).mkdir(parents=True)
        state = {
            "params": self.get_params(), "task": self.task_, "names": list(self.entity_names_),
            "size": list(self.image_size_), "mean": self.mean_.tolist(), "std": self.std_.tolist(),
        }  # fmt: skip
        (Path(path) / "plain.json").write_text(json.dumps(state))

    @classmethod
    def load(cls, path):
        import json
        from pathlib import Path

        s = json.loads((Path(path) / "plain.json").read_text())
        det = cls(**s["params"])
        det.task_, det.entity_names_, det.image_size_ = (
            s["task"],
            tuple(s["names"]),
            tuple(s["size"]),
        )
        det.mean_, det.std_ = np.array(s["mean"]), np.array(s["std"])
        return det


def test_plain_protocol_detector_runs_everywhere(toy_data, tmp_path):
    """A class that only satisfies the Detector protocol passes check_detector, is calibrated by
    the pipeline and monitored online, exactly like a BaseDetector subclass."""
    from watchdog.detectors.base import BaseDetector, Detector
    from watchdog.evaluation.pipeline import calibrate, evaluate
    from watchdog.online.monitor import OnlineMonitor

    nom, fail = toy_data
    det: Detector = PlainZScore()
    assert not isinstance(det, BaseDetector)
    check_detector(det, nom[:6], test_episodes=[fail[0], nom[6]], tmp_dir=tmp_path)
    assert isinstance(det, Detector)  # fitted: the fitted attributes are protocol members too
    cal = calibrate(det.fit(nom[:6]), nom[6:], alpha=0.2)
    mon = OnlineMonitor(det, cal)
    for ep in fail[:3]:
        log = mon.run(ep)
        batch = det.score(ep)
        np.testing.assert_array_equal(log.scores, batch)
        assert log.alarms == cal.decide(batch, ep.fps).tolist()
        assert log.entity_scores == []  # does not attribute
    record, _ = evaluate(det, cal, fail + nom[6:])
    assert (record["detector"], record["task"]) == ("test-plain-z", "toy_pick_place")
    assert record["localisation"] is None
