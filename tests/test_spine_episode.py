import dataclasses

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from watchdog import Episode, EpisodeError, forward_fill
from watchdog.core.episode import PLACEHOLDER, CausalFill
from watchdog.testing.toy import toy_episode


def _ep(**kw):
    base = dict(
        task="t",
        entity_names=("a", "b"),
        entity_classes=[0, 1],
        positions=np.zeros((6, 2, 2)),
        valid=np.ones((6, 2), bool),
        labels=np.zeros(6),
        image_size=(32, 48),
        fps=10.0,
        episode_id="e1",
    )
    base.update(kw)
    return Episode(**base)


def test_valid_episode_and_views():
    ep = _ep(positions=np.full((6, 2, 2), 16.0))
    assert ep.T == 6 and ep.C == 2
    np.testing.assert_allclose(ep.normalized_positions[0, 0], [16 / 48, 16 / 32])
    with pytest.raises(ValueError):
        ep.positions[0, 0, 0] = 1.0  # immutable arrays


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(positions=np.zeros((6, 3, 2))), "positions"),
        (dict(valid=np.ones((5, 2))), "valid"),
        (dict(labels=np.ones(6)), "labels"),
        (dict(labels=[0, 0, 1, 0, 1, 1], onset_step=2, failure="drop"), "labels"),
        (dict(onset_step=9, failure="drop", labels=np.zeros(6)), "onset_step"),
        (dict(failure="drop"), "onset_step"),
        (dict(entity_names=("a", "a")), "entity_names"),
        (dict(image_size=(0, 10)), "image_size"),
        (dict(fps=0.0), "fps"),
        (dict(world_positions=np.zeros((6, 2, 2))), "world_positions"),
        (dict(meta={"x": object()}), "meta"),
    ],
)
def test_validation_names_field_and_episode(change, field):
    with pytest.raises(EpisodeError, match=rf"episode 'e1': field '{field}'"):
        _ep(**change)


def test_nan_on_valid_step_is_refused_but_fine_when_invalid_after_fill():
    pos = np.zeros((6, 2, 2))
    pos[3, 1] = np.nan
    with pytest.raises(EpisodeError, match="non-finite coordinate at step 3 for entity 'b'"):
        _ep(positions=pos)
    valid = np.ones((6, 2), bool)
    valid[3, 1] = False
    ep = _ep(positions=forward_fill(pos, valid), valid=valid)
    assert np.isfinite(ep.positions).all()


def test_prefix_cuts_labels_and_onset():
    ep = toy_episode(1, offset=(15.0, 0.0))
    assert ep.onset_step is not None
    before = ep.prefix(ep.onset_step)
    assert before.onset_step is None and before.failure == "nominal" and not before.labels.any()
    after = ep.prefix(ep.onset_step + 1)
    assert after.onset_step == ep.onset_step and after.labels[-1] == 1
    with pytest.raises(EpisodeError):
        ep.prefix(0)


def test_digest_tracks_content():
    a, b = toy_episode(5), toy_episode(5)
    assert a.digest() == b.digest()
    assert toy_episode(6).digest() != a.digest()
    pos = a.positions.copy()
    pos[3, 0, 0] += 1e-9
    assert a.replace(positions=pos).digest() != a.digest()
    assert dataclasses.replace(a, episode_id="other").digest() == a.digest()


@given(st.lists(st.lists(st.booleans(), min_size=3, max_size=3), min_size=1, max_size=30))
def test_forward_fill_is_the_causal_rule(rows):
    """Held last valid value after a gap, zeros before the first valid step, no look-ahead;
    junk at invalid steps is ignored; CausalFill gives the same one step at a time."""
    valid = np.array(rows, dtype=bool)  # (T, C)
    T, C = valid.shape
    pos = np.stack([np.arange(T) * 10.0 + c for c in range(C)], 1)[..., None].repeat(2, -1)
    out = forward_fill(np.where(valid[..., None], pos, np.nan), valid)
    for t in range(T):
        for c in range(C):
            src = [k for k in range(t + 1) if valid[k, c]]
            assert out[t, c, 0] == (pos[src[-1], c, 0] if src else PLACEHOLDER)
    junk = np.where(valid[..., None], pos, -7.0)
    np.testing.assert_array_equal(forward_fill(junk, valid), out)
    for t in range(1, T + 1):  # a prefix's fill is the fill's prefix
        np.testing.assert_array_equal(forward_fill(pos[:t], valid[:t]), out[:t])
    fill = CausalFill(C)
    np.testing.assert_array_equal(np.stack([fill.update(junk[t], valid[t]) for t in range(T)]), out)


def test_forward_fill_no_longer_back_fills():
    """The issue's example: [nan, nan, nan, 10, nan, 20] -> [0, 0, 0, 10, 10, 20]."""
    x = np.array([np.nan, np.nan, np.nan, 10, np.nan, 20])
    valid = np.isfinite(x)[:, None]
    pos = np.stack([x, x], -1)[:, None]
    np.testing.assert_array_equal(forward_fill(pos, valid)[:, 0, 0], [0, 0, 0, 10, 10, 20])
