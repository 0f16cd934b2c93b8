import numpy as np
import pytest
from conftest import StepwiseNearestDetector

from watchdog.detector import check_detector, read_header
from watchdog.errors import CheckError, DatasetError, EntityMismatchError, NotFittedError


def test_good_detector_passes(toy_data, tmp_path):
    nom, fail = toy_data
    check_detector(
        StepwiseNearestDetector(), nom[:8], test_episodes=fail + nom[8:], tmp_dir=tmp_path
    )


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
