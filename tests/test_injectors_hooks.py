"""The ``rollout(on_record=...)`` monitor hook (safe stop) and live injected episodes."""

from __future__ import annotations

import numpy as np
import pytest

import failure_injectors as fi
import sim_tasks


class Recorder:
    def __init__(self, stop_at: int | None = None) -> None:
        self.stop_at = stop_at
        self.frames: list[int] = []
        self.pos: list[np.ndarray] = []
        self.valid: list[np.ndarray] = []

    def __call__(self, i: int, pos: np.ndarray, valid: np.ndarray) -> bool:
        assert pos.dtype == np.float64 and valid.dtype == bool
        self.frames.append(i)
        self.pos.append(pos)
        self.valid.append(valid)
        return self.stop_at is not None and i >= self.stop_at


@pytest.mark.parametrize("name", sorted(sim_tasks.SCENES))
def test_on_record_sees_the_episode_values(name) -> None:
    scene = fi.get_scene(name)
    rec = Recorder()
    # a lowered camera loses entities at the image border, from the first frame on in both
    # scenes (and again mid-episode on the table): invalid frames get filled
    v = sim_tasks.SceneVariation(camera_shift=(0.0, 0.0, -0.3))
    ep = sim_tasks.rollout(scene, 4, on_record=rec, variation=v)
    assert rec.frames == list(range(ep.T))
    pos, valid = np.stack(rec.pos), np.stack(rec.valid)
    np.testing.assert_array_equal(valid, ep.valid)
    assert not valid[0].all()  # a leading gap: the case a back-fill would get wrong
    # exact everywhere: the Episode's fill is the live one (no back-fill of leading gaps)
    np.testing.assert_array_equal(pos, ep.positions)
    assert ep.meta["stopped_at_frame"] is None
    # the same episode as without the hook
    assert ep.digest() == sim_tasks.rollout(scene, 4, variation=v).digest()


def test_on_record_safe_stop() -> None:
    scene = fi.get_scene("conveyor_sorting")
    full = sim_tasks.rollout(scene, 1)
    rec = Recorder(stop_at=57)
    ep = sim_tasks.rollout(scene, 1, on_record=rec)
    assert ep.T == 58 and rec.frames[-1] == 57
    assert ep.meta["stopped_at_frame"] == 57 and ep.meta["truncated"]
    np.testing.assert_array_equal(ep.world_positions, full.world_positions[:58])
    np.testing.assert_array_equal(ep.actions, full.actions[:58])


def test_live_injected_episode_stopped_before_and_after_the_onset() -> None:
    ref = fi.make_episode("conveyor_sorting", 8, "swap")
    k = ref.onset_step
    before = fi.make_episode("conveyor_sorting", 8, "swap", on_record=Recorder(stop_at=k - 5))
    assert before.T == k - 4 and before.failure == "nominal" and not before.labels.any()
    assert before.meta["injection"]["onset_step"] == k  # the true onset is still known
    after = fi.make_episode("conveyor_sorting", 8, "swap", on_record=Recorder(stop_at=k + 10))
    assert after.T == k + 11 and after.onset_step == k and after.labels.sum() == 11
    np.testing.assert_array_equal(after.positions, ref.positions[: k + 11])
