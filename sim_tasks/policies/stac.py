"""STAC: the action-consistency failure detector of Sentinel, for the flow policy (issue #19 item 7).

Sentinel (Agia et al., 2024) watches a generative policy that samples action chunks: when the
policy is in a state it knows, the chunks it predicts at successive re-planning steps agree on
the actions they share; when it is lost, its predictions jump. STAC (statistical temporal action
consistency) scores step ``t`` by a statistical distance between the two sets of K sampled
chunks on their overlap. Here, with ``chunk`` frame-rate actions per chunk (the chunk of frame
``t`` covers frames ``t + 1 .. t + chunk``):

* at each recorded frame ``t`` the flow policy samples K chunks from its features
  (:func:`sim_tasks.policies.frame_features` of the recorded episode, exactly what it saw in
  the loop), in standardised action units;
* ``score[t]`` = squared MMD, RBF kernel ``k(a, b) = exp(-|a - b|^2 / (2 h^2))`` (the biased
  V-statistic), between ``chunks[t - 1][:, 1:]`` and ``chunks[t][:, :-1]`` (frames ``t + 1 ..
  t + chunk - 1``), flattened; ``score[0] = 0``.

Causal: ``score[t]`` uses frames ``t - 1`` and ``t`` only; the sampler's noise of frame ``t``
is row ``t`` of one ``default_rng(seed)`` draw filled frame by frame, so a truncated episode
has the same scores. ``fit`` sets the bandwidth ``h`` by the median heuristic (median pairwise
distance of the overlapping samples on nominal episodes); the threshold comes from the
project's conformal calibrator on the same calibration split as every other detector
(``scripts/natural_vs_injected.py``). It needs the policy at score time, so it lives next to
the policy, not under ``watchdog.detectors`` (the library never imports the testbed).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from watchdog.core.episode import Episode
from watchdog.core.errors import ConfigError, DatasetError

from . import FLOW_STEPS, BCPolicy, frame_features

__all__ = ["STAC", "rbf_mmd2"]


def rbf_mmd2(x: np.ndarray, y: np.ndarray, bandwidth: float) -> float:
    """Biased squared MMD between samples ``x`` and ``y`` under an RBF kernel.

    Shapes:
        x (n, D), y (m, D) -> scalar
        mean k(x, x') + mean k(y, y') - 2 mean k(x, y), k = exp(-|a - b|^2 / (2 h^2))
    """
    return float(_mmd2_batch(np.asarray(x)[None], np.asarray(y)[None], bandwidth)[0])


def _sqdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(B, n, D), (B, m, D) -> (B, n, m) squared distances."""
    d = a[:, :, None, :] - b[:, None, :, :]
    return np.einsum("bnmd,bnmd->bnm", d, d)


def _mmd2_batch(x: np.ndarray, y: np.ndarray, h: float) -> np.ndarray:
    """(B, n, D), (B, m, D) -> (B,) biased squared MMD per batch row."""
    g = -0.5 / (h * h)
    kxx = np.exp(g * _sqdist(x, x)).mean(axis=(1, 2))
    kyy = np.exp(g * _sqdist(y, y)).mean(axis=(1, 2))
    kxy = np.exp(g * _sqdist(x, y)).mean(axis=(1, 2))
    return kxx + kyy - 2.0 * kxy


class STAC:
    """Sentinel's STAC score of a flow policy's recorded rollouts (module docstring).

    Args:
        policy: A flow :class:`~sim_tasks.policies.BCPolicy` (``kind="flow"``).
        n_samples: K chunks sampled per frame.
        bandwidth: RBF bandwidth ``h`` in standardised action units; None: the median
            heuristic, set by :meth:`fit`.
        seed: The sampler's noise seed.

    Attributes:
        bandwidth_: The bandwidth in use (after :meth:`fit`).
    """

    name = "stac"

    def __init__(
        self,
        policy: BCPolicy,
        n_samples: int = 16,
        bandwidth: float | None = None,
        seed: int = 0,
    ) -> None:
        self.policy = policy
        self.n_samples = n_samples
        self.bandwidth = bandwidth
        self.seed = seed

    def _check(self) -> None:
        if self.policy.config.kind != "flow":
            raise ConfigError(
                f"STAC needs a generative policy (kind 'flow'), got {self.policy.config.kind!r}"
            )
        if self.policy.config.chunk < 2:
            raise ConfigError("STAC needs chunks of >= 2 actions (they must overlap)")
        if isinstance(self.n_samples, bool) or not isinstance(self.n_samples, int):
            raise ConfigError(f"STAC n_samples must be an integer >= 2, got {self.n_samples!r}")
        if self.n_samples < 2:
            raise ConfigError(f"STAC n_samples must be an integer >= 2, got {self.n_samples!r}")

    def fit(self, episodes: Sequence[Episode]) -> STAC:
        """Set ``bandwidth_`` (the given one, or the median heuristic on ``episodes``)."""
        self._check()
        if self.bandwidth is not None:
            if not (np.isfinite(self.bandwidth) and self.bandwidth > 0):
                raise ConfigError(f"STAC bandwidth must be > 0, got {self.bandwidth!r}")
            self.bandwidth_ = float(self.bandwidth)
            return self
        dists = []
        for ep in episodes:
            prev, cur = self._overlaps(self.chunks(ep))
            both = np.concatenate([prev, cur], axis=1)  # (T - 1, 2K, D)
            d = np.sqrt(_sqdist(both, both))
            iu = np.triu_indices(both.shape[1], 1)
            dists.append(d[:, iu[0], iu[1]].ravel())
        if not dists:
            raise ConfigError("STAC.fit: no episodes to set the bandwidth from")
        self.bandwidth_ = float(max(np.median(np.concatenate(dists)), 1e-6))
        return self

    def chunks(self, episode: Episode) -> np.ndarray:
        """K sampled chunks per frame, standardised.

        Shapes:
            -> (T, K, chunk, 5)
        """
        import torch

        pol, cfg = self.policy, self.policy.config
        ep = episode
        if ep.proprio is None:
            raise DatasetError(
                f"episode {ep.episode_id}: no proprio, STAC cannot rebuild the policy's inputs"
            )
        f = frame_features(
            ep.positions, ep.valid, ep.proprio, np.arange(ep.T) / ep.fps, ep.image_size,
            cfg.features,
        )  # fmt: skip
        x = (f - pol.stats["x_mean"]) / pol.stats["x_std"]  # (T, F)
        T, K, D = ep.T, self.n_samples, cfg.chunk * 5
        noise = np.random.default_rng(self.seed).standard_normal((T, K, D))  # row t: frame t
        xt = torch.from_numpy(np.repeat(x, K, axis=0))
        z = torch.from_numpy(noise.reshape(T * K, D))
        with torch.no_grad():
            for i in range(FLOW_STEPS):  # the policy's own Euler sampler, batched
                t = torch.full((T * K, 1), i / FLOW_STEPS, dtype=torch.float64)
                z = z + pol.net(torch.cat([xt, z, t], dim=1)) / FLOW_STEPS
        return z.numpy().reshape(T, K, cfg.chunk, 5)

    @staticmethod
    def _overlaps(chunks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T, K, chunk, 5) -> the overlapping parts (T - 1, K, (chunk - 1) * 5) of frames
        t - 1 (its actions 1..) and t (its actions ..chunk - 1), for t = 1 .. T - 1."""
        T, K = chunks.shape[:2]
        prev = chunks[:-1, :, 1:].reshape(T - 1, K, -1)
        cur = chunks[1:, :, :-1].reshape(T - 1, K, -1)
        return prev, cur

    def score(self, episode: Episode) -> np.ndarray:
        """(T,) STAC score per frame (0 at frame 0)."""
        h: float | None = getattr(self, "bandwidth_", None)
        if h is None:
            raise ConfigError("STAC.score: call fit() first")
        out = np.zeros(episode.T)
        if episode.T > 1:
            prev, cur = self._overlaps(self.chunks(episode))
            out[1:] = _mmd2_batch(prev, cur, h)
        return out

    def get_params(self) -> dict[str, Any]:
        return {"n_samples": self.n_samples, "bandwidth": self.bandwidth, "seed": self.seed}
