"""SAM2 video tracking with a random-weight sam2.1 hiera-tiny at a small image size (offline)."""

from __future__ import annotations

import numpy as np
import pytest

from watchdog.core.errors import ConfigError, NotAvailableError
from watchdog.perception import OracleInitialiser, make_tracker
from watchdog.perception.synthetic import moving_shapes
from watchdog.perception.tiny import tiny_sam2
from watchdog.perception.trackers.sam2 import SAM2Tracker, build_predictor

pytest.importorskip("sam2")
pytest.importorskip("hydra")


@pytest.fixture(scope="module")
def predictor() -> object:
    return tiny_sam2(image_size=64)


@pytest.fixture(scope="module")
def video() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    frames, ent, names = moving_shapes(T=4, size=(48, 64), n_objects=2, seed=2)
    init = OracleInitialiser(ent[0], names).initialise(frames[0], "synthetic")
    return frames, init.boxes, init.found


def test_random_weights_track_runs(predictor, video) -> None:
    frames, boxes, found = video
    tr = SAM2Tracker(predictor=predictor).track(frames, boxes, found)
    assert tr.positions.shape == (4, 3, 2) and tr.valid.shape == (4, 3)
    assert np.isfinite(tr.positions).all() and tr.backend == "sam2"
    assert tr.info["image_size"] == 64 and tr.seconds_per_frame > 0
    # untrained masks are meaningless; what must hold is the shared fill rule
    assert np.isnan(tr.raw[~tr.valid]).all()


def test_every_pixel_mask_gives_the_image_centre(predictor, video) -> None:
    frames, boxes, found = video
    tr = SAM2Tracker(predictor=predictor, mask_threshold=-np.inf).track(frames, boxes, found)
    assert tr.valid.all()
    np.testing.assert_allclose(tr.positions, np.broadcast_to([31.5, 23.5], tr.positions.shape))


def test_absent_entity_is_never_prompted(predictor, video) -> None:
    frames, boxes, found = video
    present = found.copy()
    present[0] = False
    tr = SAM2Tracker(predictor=predictor, mask_threshold=-np.inf).track(frames, boxes, present)
    assert not tr.valid[:, 0].any() and tr.valid[:, 1:].all()


def test_build_errors(tmp_path) -> None:
    with pytest.raises(ConfigError, match="give a checkpoint"):
        make_tracker("sam2")
    with pytest.raises(NotAvailableError, match="does not exist"):
        SAM2Tracker(tmp_path / "sam2.1_hiera_tiny.pt")
    with pytest.raises(ConfigError, match="image_size"):
        build_predictor("tiny", None, image_size=100)
    with pytest.raises(ConfigError, match="unknown config"):
        build_predictor("configs/nope.yaml", None)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="cannot build"):
        SAM2Tracker(bad)
