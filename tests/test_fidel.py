"""FIDeL visual baseline: contract on rendered episodes, exact OT, hold-last grid, heatmaps,
feature extractors (hist+HOG; DINOv2 from a tiny random-weight local checkpoint), errors.

Episodes are short MuJoCo rollouts (30 frames at 96², ~0.5 s each) with their mp4.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import sim_tasks
from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, DatasetError
from watchdog.detectors.base import check_detector
from watchdog.detectors.features import HistHogExtractor, make_extractor, patch_centres
from watchdog.detectors.fidel import FIDeL, heatmap_overlay, write_heatmap
from watchdog.detectors.registry import make_detector
from watchdog.io.video import read_frame, read_frames

N_FRAMES = 30
SIZE = (96, 96)


def _roll(scene, seed: int, path: Path, variation=None) -> Episode:
    ep = sim_tasks.rollout(
        scene,
        seed,
        render=True,
        image_size=SIZE,
        video_path=path,
        max_frames=N_FRAMES,
        variation=variation,
    )
    return ep.replace(meta={**ep.meta, "video": path.name}, root=str(path.parent))


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> dict[str, list[Episode]]:
    from sim_tasks.mjcf import Distractor, SceneVariation

    d = tmp_path_factory.mktemp("fidel_videos")
    scene = sim_tasks.make_scene("table_setting")
    nominal = [_roll(scene, s, d / f"nominal_{s}.mp4") for s in range(5)]
    variations = {
        "camera_shift": SceneVariation(camera_shift=(0.08, 0.0, 0.05)),
        "lighting": SceneVariation(light_scale=0.4),
        "distractor": SceneVariation(
            distractors=(
                Distractor("cube", size=(0.05, 0.05, 0.05), pos=(-0.3, 0.1, 0.05), collide=False),
            )
        ),
    }
    benign = [_roll(scene, 11, d / f"{k}.mp4", v) for k, v in variations.items()]
    return {"train": nominal[:4], "held_out": nominal[4:], "benign": benign}


@pytest.fixture(scope="module")
def fitted(episodes) -> FIDeL:
    return FIDeL().fit(episodes["train"])


# ------------------------------------------------------------------------------- contract
def test_check_detector_on_rendered_episodes(episodes):
    check_detector(
        FIDeL(), episodes["train"], test_episodes=[*episodes["held_out"], episodes["benign"][0]]
    )


def test_check_detector_progress_alignment(episodes):
    check_detector(
        FIDeL(align="progress", frame_stride=3, window=6),
        episodes["train"][:3],
        test_episodes=episodes["held_out"],
        n_prefix=3,
    )


def test_registry_builds_fidel():
    det = make_detector("fidel", frame_stride=2)
    assert isinstance(det, FIDeL) and det.frame_stride == 2


# ------------------------------------------------------------------------------- scoring
def test_benign_visual_changes_raise_scores(fitted, episodes):
    """The paper's claim: a vision-only detector is fooled by benign visual changes."""
    nominal_max = max(fitted.score(ep).max() for ep in episodes["held_out"])
    for ep in episodes["benign"]:
        assert fitted.score(ep).max() > nominal_max, ep.benign


def test_hold_last_on_fixed_grid(fitted, episodes):
    ep = episodes["held_out"][0]
    s = fitted.score(ep)
    k = fitted.frame_stride
    for t in range(ep.T):
        assert s[t] == s[t - t % k]
    assert np.array_equal(fitted.grid_steps(12), [0, 5, 10])


def _write_avi(path: Path, frames: np.ndarray) -> None:
    """Intra-frame (MJPG) video, so a frame's pixels never depend on the other frames."""
    import cv2

    h, w = frames.shape[1:3]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15, (w, h))
    assert out.isOpened()
    for f in frames:
        out.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    out.release()


def test_future_frames_do_not_change_past_scores(fitted, episodes, tmp_path):
    """Causality on the frames themselves (check_detector only scrambles positions)."""
    ep = episodes["held_out"][0]
    frames = read_frames(ep.video_path())
    changed = frames.copy()
    changed[17:] = 255 - changed[17:]
    _write_avi(tmp_path / "same.avi", frames)
    _write_avi(tmp_path / "changed.avi", changed)
    s1, s2 = (
        fitted.score(ep.replace(meta={"video": str(tmp_path / n)}, root=None))
        for n in ("same.avi", "changed.avi")
    )
    np.testing.assert_array_equal(s1[:20], s2[:20])  # frame 15's score is held to step 19
    assert (s2[20:] > s1[20:]).all()


def test_training_frames_cost_zero(fitted, episodes):
    """A training episode's own frames are in the memory: every raw cost is exactly 0."""
    s = fitted.score(episodes["train"][1])
    np.testing.assert_allclose(s, -fitted.cost_mean_ / fitted.cost_std_, atol=1e-9)


def test_min_cost_is_brute_force_min_of_ot_emd2(fitted, episodes):
    """The lower-bound pruning returns the exact minimum of ``ot.emd2`` over the window."""
    import ot

    ep = episodes["benign"][1]
    _, feats = fitted._episode_features(ep)
    P = feats.shape[1]
    a = np.full(P, 1.0 / P)
    pc = patch_centres(fitted.extractor().grid)
    pos_d2 = fitted.position_weight**2 * ((pc[:, None] - pc[None]) ** 2).sum(-1)
    for j in (0, 3, len(feats) - 1):
        t = j * fitted.frame_stride
        x = feats[j].astype(np.float64)
        costs = []
        for m in fitted._candidates(t):
            y = fitted.mem_feats_[m].astype(np.float64)
            M = np.sqrt(((x[:, None] - y[None]) ** 2).sum(-1) + pos_d2)
            costs.append(ot.emd2(a, a, M))
        target = min(t, int(fitted.mem_index_.max()))
        expect = np.flatnonzero(np.abs(fitted.mem_index_ - target) <= fitted.window)
        assert np.array_equal(fitted._candidates(t), expect) and len(costs) == len(expect)
        np.testing.assert_allclose(fitted._min_cost(feats[j], t), min(costs), rtol=1e-9, atol=1e-12)


def test_window_clips_to_last_nominal_frame(fitted):
    """A frame past every nominal end is compared with the nominal final frames."""
    cand = fitted._candidates(10_000)
    assert len(cand) > 0
    last = fitted.mem_index_.max()
    assert (fitted.mem_index_[cand] >= last - fitted.window).all()


def test_loo_normalisation(fitted, episodes):
    assert fitted.loo_costs_.shape == fitted.mem_index_.shape
    assert (fitted.loo_costs_ > 0).all()
    assert fitted.cost_mean_ == pytest.approx(fitted.loo_costs_.mean())
    assert fitted.cost_std_ == pytest.approx(fitted.loo_costs_.std())
    held = np.concatenate([fitted.score(ep) for ep in episodes["held_out"]])
    assert abs(float(np.median(held))) < 3.0


def test_single_episode_fit_uses_raw_costs(episodes):
    det = FIDeL().fit(episodes["train"][:1])
    assert (det.cost_mean_, det.cost_std_) == (0.0, 1.0)
    assert np.isfinite(det.score(episodes["held_out"][0])).all()


def test_scoring_is_cached_per_video(fitted, episodes):
    ep = episodes["held_out"][0]
    fitted.score(ep)
    key = next(k for k in fitted._cost_cache if k[0].endswith(Path(ep.meta["video"]).name))
    assert not np.isnan(fitted._cost_cache[key]).any()
    fitted._cost_cache[key][:] = 123.0  # a cached raw cost is reused, not recomputed
    try:
        assert np.allclose(fitted.score(ep), (123.0 - fitted.cost_mean_) / fitted.cost_std_)
    finally:
        fitted._cost_cache.pop(key)


# ------------------------------------------------------------------------------- online
def test_push_frame_stream_equals_score(fitted, episodes):
    ep = episodes["benign"][0]
    frames = read_frames(ep.video_path())
    stream = fitted.stream(ep)
    online = np.array([stream.push_frame(frames[t]) for t in range(ep.T)])  # type: ignore[attr-defined]
    np.testing.assert_allclose(online, fitted.score(ep), rtol=1e-9, atol=1e-9)


def test_online_monitor_replays_video(fitted, episodes):
    """OnlineMonitor (as in ``watchdog monitor`` replays) == batch scoring, alarms included."""
    from watchdog.evaluation.pipeline import calibrate
    from watchdog.online.monitor import OnlineMonitor

    cal = calibrate(fitted, episodes["held_out"] + episodes["train"][:2], alpha=0.4)
    mon = OnlineMonitor(fitted, cal)
    ep = episodes["benign"][2]
    log = mon.run(ep)
    np.testing.assert_allclose(log.scores, fitted.score(ep), rtol=1e-9, atol=1e-9)
    assert log.alarms == [bool(v > cal.threshold_) for v in log.scores]


def test_semantic_filter_hook(episodes):
    det = FIDeL().fit(episodes["train"][:3])
    ep = episodes["benign"][0]
    before = det.score(ep)
    seen = []

    def veto(frame, heat, z, t):
        assert frame.shape == (*SIZE, 3) and heat.shape == (8, 8) and t % det.frame_stride == 0
        seen.append(t)
        return 0.0

    det.set_semantic_filter(veto, above=1.0)
    after = det.score(ep)
    assert seen and np.all(after[before > 1.0] == 0.0)
    assert np.array_equal(after[before <= 1.0], before[before <= 1.0])
    stream = det.stream(ep)
    online = [stream.update(ep.positions[t], ep.valid[t]) for t in range(ep.T)]
    np.testing.assert_allclose(online, after)
    det.set_semantic_filter(None)
    np.testing.assert_allclose(det.score(ep), before)


# ------------------------------------------------------------------------------- heatmap
def test_heatmap_and_overlay(fitted, episodes, tmp_path):
    ep = episodes["benign"][0]
    t = 12
    heat = fitted.heatmap(ep, t)
    assert heat.shape == (8, 8) and (heat >= 0).all()
    raw = fitted.score(ep)[t] * fitted.cost_std_ + fitted.cost_mean_
    assert heat.mean() <= raw + 1e-9  # per-patch minima are below the best frame's patch costs
    frame = read_frame(ep.video_path(), 10)
    over = heatmap_overlay(frame, heat)
    assert over.shape == frame.shape and over.dtype == np.uint8
    out = write_heatmap(tmp_path / "h.png", fitted, ep, t)
    import cv2

    img = cv2.imread(str(out))
    assert img.shape == (SIZE[0], 2 * SIZE[1], 3)
    with pytest.raises(ConfigError):
        fitted.heatmap(ep, ep.T)


# ------------------------------------------------------------------------------- errors
def test_missing_video_is_one_line_dataset_error(fitted, episodes):
    ep = episodes["held_out"][0].replace(meta={"video": "nowhere.mp4"}, episode_id="ep-x")
    for call in (lambda: fitted.score(ep), lambda: FIDeL().fit([ep])):
        with pytest.raises(DatasetError) as info:
            call()
        msg = str(info.value)
        assert "ep-x" in msg and "\n" not in msg
    bare = episodes["held_out"][0].replace(meta={}, episode_id="ep-y")
    with pytest.raises(DatasetError, match="ep-y"):
        fitted.score(bare)


def test_video_shorter_than_episode(fitted, episodes):
    ep = episodes["held_out"][0]
    longer = ep.replace(
        positions=np.concatenate([ep.positions, ep.positions[-5:]]),
        valid=np.concatenate([ep.valid, ep.valid[-5:]]),
        labels=np.zeros(ep.T + 5, np.int8),
        world_positions=None,
        actions=None,
        proprio=None,
    )
    with pytest.raises(DatasetError, match="frames"):
        fitted.score(longer)


@pytest.mark.parametrize(
    "params",
    [{"frame_stride": 0}, {"window": -1}, {"align": "time"}, {"position_weight": -1.0}],
)
def test_bad_params(params, episodes):
    with pytest.raises(ConfigError):
        FIDeL(**params).fit(episodes["train"][:2])


def test_saved_model_has_no_pickles(fitted, tmp_path):
    fitted.save(tmp_path / "m")
    with np.load(tmp_path / "m" / "arrays.npz", allow_pickle=False) as z:
        assert z["mem_feats"].dtype == np.float16
        assert z["mem_feats"].shape[1:] == (64, fitted.extractor().dim)  # type: ignore[attr-defined]


# ------------------------------------------------------------------------------- features
def test_hist_hog_features():
    ext = HistHogExtractor()
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(3, 96, 80, 3), dtype=np.uint8)
    f = ext(frames)
    assert f.shape == (3, 64, 4**3 + 4 * 9) and f.dtype == np.float32
    assert (np.linalg.norm(f, axis=-1) <= 1 + 1e-5).all()
    np.testing.assert_array_equal(ext(frames[1:2]), f[1:2])  # per-frame, batch-independent
    flat = np.full((1, 64, 64, 3), 128, np.uint8)
    g = ext(flat)[0]
    np.testing.assert_allclose(g[:, 64:], 0.0, atol=1e-7)  # no gradients, no HOG
    np.testing.assert_allclose(np.linalg.norm(g[:, :64], axis=1), np.sqrt(0.5), rtol=1e-6)
    with pytest.raises(ConfigError):
        HistHogExtractor(image_size=100)
    with pytest.raises(ConfigError):
        make_extractor("sift")
    with pytest.raises(ConfigError):
        make_extractor("dinov2")


def test_patch_centres_row_major():
    pc = patch_centres((2, 4))
    assert pc.shape == (8, 2)
    np.testing.assert_allclose(pc[1], [0.375, 0.25])
    np.testing.assert_allclose(pc[4], [0.125, 0.75])


@pytest.fixture(scope="module")
def tiny_dinov2(tmp_path_factory) -> str:
    pytest.importorskip("torch")
    transformers = pytest.importorskip("transformers")
    cfg = transformers.Dinov2Config(
        hidden_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=64,
        patch_size=8,
        image_size=64,
    )
    path = tmp_path_factory.mktemp("tiny_dinov2")
    transformers.Dinov2Model(cfg).save_pretrained(path)
    return str(path)


def test_dinov2_extractor_offline(tiny_dinov2, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    ext = make_extractor("dinov2", model_path=tiny_dinov2, image_size=64, grid=4, batch_size=4)
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, size=(6, 96, 96, 3), dtype=np.uint8)
    f = ext(frames)
    assert f.shape == (6, 16, 32) and f.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(f, axis=-1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(ext(frames[5:]), f[5:], rtol=1e-5, atol=1e-6)  # padding-safe
    with pytest.raises(DatasetError):
        make_extractor("dinov2", model_path=os.fspath(Path(tiny_dinov2) / "missing"))


def test_fidel_with_dinov2_passes_check(tiny_dinov2, episodes, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    det = FIDeL(features="dinov2", model_path=tiny_dinov2, image_size=64, grid=4)
    check_detector(det, episodes["train"][:3], test_episodes=episodes["held_out"], n_prefix=3)
    assert det.mem_feats_.shape[1:] == (16, 32)
