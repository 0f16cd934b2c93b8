"""Learned window baselines (AE-Recon, logpZO, lopO): contract, overfitting, scores."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import check_frame_options

torch = pytest.importorskip("torch")

from watchdog.core.episode import forward_fill  # noqa: E402
from watchdog.core.errors import ConfigError  # noqa: E402
from watchdog.detectors.base import check_detector  # noqa: E402
from watchdog.detectors.learned import AERecon, LogpZO, LopO, WindowFeatures  # noqa: E402
from watchdog.detectors.registry import make_detector  # noqa: E402
from watchdog.detectors.windows import window_frame_index  # noqa: E402
from watchdog.testing.toy import toy_dataset  # noqa: E402

# Batched (all windows stacked) vs streamed (one window) float32 passes differ by matmul
# reassociation only (~1e-7 relative); lopO adds autograd vector-Jacobian products, same story.
RTOL, ATOL = 1e-5, 1e-6


@pytest.fixture(scope="module")
def data():
    nom, fail = toy_dataset(5, 2, seed=12)
    return nom[:4], [fail[0], nom[4], fail[1]]


@pytest.mark.parametrize("cls", [AERecon, LogpZO, LopO], ids=lambda c: c.name)
def test_check_detector(cls, data, tmp_path):
    train, tests = data
    check_detector(
        cls(preset="tiny", progress=False),
        train,
        test_episodes=tests,
        tmp_dir=tmp_path,
        rtol=RTOL,
        atol=ATOL,
    )


def test_registry():
    for name, cls in (("ae-recon", AERecon), ("logpzo", LogpZO), ("lopo", LopO)):
        det = make_detector(name, preset="cpu")
        assert type(det) is cls and det.resolved_config().hidden == 128
    with pytest.raises(ConfigError, match="unknown config keys"):
        AERecon(config={"latent_dim": 3}).resolved_config()


def test_autoencoder_overfits_a_tiny_batch():
    (ep,), _ = toy_dataset(1, 0, seed=4)
    det = AERecon(
        preset="tiny",
        config={"batch_size": 512, "val_fraction": 0.0, "lr": 3e-3},
        epochs=200,
        progress=False,
    ).fit([ep])
    losses = [h["train_loss"] for h in det.history_]
    assert losses[-1] <= losses[0] / 10, (losses[0], losses[-1])


def _windows(det, ep):
    m = det.resolved_config().window
    idx = window_frame_index(ep.T, m)
    pos = torch.as_tensor(ep.normalized_positions, dtype=torch.float32)[idx]
    return pos, torch.tensor(ep.valid)[idx]


def test_logpzo_is_one_step_noise_norm(data):
    train, tests = data
    det = LogpZO(preset="tiny", progress=False).fit(train)
    x, xv = _windows(det, tests[0])
    with torch.no_grad():
        f = det.model_.features(x, xv)
        z = f + det.model_(f, torch.zeros(len(f)))
    np.testing.assert_allclose(det.score(tests[0]), (z.double() ** 2).sum(-1).numpy(), rtol=1e-6)


def test_lopo_probes_fixed_and_likelihood_sane(data):
    train, tests = data
    det = LopO(preset="tiny", progress=False).fit(train)
    probes = det.model_.probes
    cfg = det.resolved_config()
    assert probes.shape == (cfg.ode_steps, cfg.n_probes, 3 * cfg.window * 3)  # positions, validity
    assert set(probes.unique().tolist()) == {-1.0, 1.0}
    s1, s2 = det.score(tests[0]), det.score(tests[0])
    np.testing.assert_array_equal(s1, s2)  # deterministic: the probes are stored, not redrawn
    # a diagonal linear field v(x) = a ⊙ x: ±1 probes give the exact divergence Σa, and Euler
    # steps give x_1 = x_0 (1 + a / S)^S, so -log p(O) is known in closed form
    D = probes.shape[-1]
    a = torch.linspace(-0.5, 0.5, D)

    class Diag(torch.nn.Module):
        def forward(self, xt):
            return xt[:, :D] * a

    det.model_.net = Diag()
    x, xv = _windows(det, tests[0])
    with torch.no_grad():
        f = det.model_.features(x, xv).double()
    x1 = f * (1 + a.double() / cfg.ode_steps) ** cfg.ode_steps
    expect = 0.5 * (x1**2).sum(-1) + 0.5 * D * np.log(2 * np.pi) - float(a.double().sum())
    np.testing.assert_allclose(det.score(tests[0]), expect.numpy(), rtol=1e-5)


def test_window_features_mask_invalid_entries():
    """Standardised over valid entries only (numpy masked arrays agree); 0 + flag where invalid."""
    rng = np.random.default_rng(0)
    x = torch.as_tensor(rng.normal(size=(50, 4, 3, 2)), dtype=torch.float32)
    xv = torch.as_tensor(rng.random((50, 4, 3)) < 0.7)
    feats = WindowFeatures(4 * 3 * 2)
    feats.fit(x, xv, floor=1e-3)
    flat = x.reshape(50, -1).double().numpy()
    mask = ~WindowFeatures.mask(xv).numpy()
    ref = np.ma.masked_array(flat, mask)
    np.testing.assert_allclose(feats.mean.numpy(), ref.mean(0).filled(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(feats.std.numpy(), ref.std(0).filled(0), rtol=1e-5, atol=1e-6)
    f = feats(x, xv)
    assert f.shape == (50, 3 * 4 * 3)
    assert torch.all(f[:, :24][torch.as_tensor(mask)] == 0)
    np.testing.assert_array_equal(f[:, 24:].numpy(), xv.reshape(50, -1).numpy())
    junk = torch.where(xv[..., None], x, torch.full_like(x, 1e6))  # placeholders ignored
    torch.testing.assert_close(feats(junk, xv), f)


def test_baselines_flag_a_large_misplacement():
    nom, fail = toy_dataset(12, 4, seed=3, offset_px=40.0)
    det = AERecon(preset="tiny", epochs=6, progress=False).fit(nom[:8])
    nom_mean = np.mean(np.concatenate([det.score(ep) for ep in nom[8:]]))
    post = np.concatenate([det.score(ep)[ep.onset_step :] for ep in fail])
    assert post.mean() > 1.5 * nom_mean


@pytest.mark.parametrize("cls", [AERecon, LogpZO], ids=lambda c: c.name)
def test_entity_scores_split_the_window_score(cls, data):
    """ae-recon / logpzo rows sum to the score; an entity unseen in the whole window gets no
    reconstruction error (ae-recon)."""
    train, tests = data
    det = cls(preset="tiny", progress=False).fit(train)
    ep = tests[0]
    valid = ep.valid.copy()
    valid[:, 1] = False
    for e in (ep, ep.replace(valid=valid, positions=forward_fill(ep.positions, valid))):
        a = det.entity_scores(e)
        np.testing.assert_allclose(a.sum(1), det.score(e), rtol=1e-5, atol=1e-6)
        if cls is AERecon:
            assert (a >= 0).all()
            if not e.valid[:, 1].any():
                assert (a[:, 1] == 0).all()


def test_lopo_does_not_attribute(data):
    from watchdog.core.errors import NotAvailableError

    train, tests = data
    det = LopO(preset="tiny", progress=False).fit(train)
    with pytest.raises(NotAvailableError, match="lopo"):
        det.entity_scores(tests[0])


@pytest.mark.parametrize("cls", [AERecon, LogpZO, LopO], ids=lambda c: c.name)
def test_scene_frame_contract_and_shift_invariance(cls, data, tmp_path):
    """frame='scene' (issue #17): the contract holds, and a global workspace shift of a test
    episode leaves its scores unchanged (the image frame does not)."""
    train, tests = data
    check_frame_options(cls, train, tests, tmp_path, RTOL, ATOL)
