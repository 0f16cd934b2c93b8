"""Spatio-temporal graph features of paper §3.1, vectorised over time.

Node features ``x_{i,t} = [p_{i,t}, p_{i,t} - p_{i,t-1}]`` (velocity 0 at t = 0) and, for every
ordered pair ``i != j``, edge features ``e_{ij,t} = [o^x, o^y, d, cos θ, sin θ]`` with
``o_ij = p_j - p_i``, ``d = |o_ij|`` and ``θ = atan2(o^y, o^x)``; for coincident points
(d = 0) we set ``θ = 0`` so that ``cos² + sin² = 1`` still holds.

Edge direction follows PyTorch Geometric's message-passing convention: ``edge_index[:, e] =
(source, target) = (j, i)``, so node ``i`` aggregates messages from its neighbours ``j`` and the
attribute of that edge is ``o_ij``, the neighbour's offset as seen from the receiver.

Invalid entities: the Episode already holds forward-filled positions (paper B.1). The graph keeps
those nodes (a fixed topology keeps windows batchable) and flags them: ``node_mask`` is the
validity and ``edge_mask`` is true only where both endpoints are valid, so a model or loss can
ignore relations that touch a missing entity.

Shapes::

    positions   (T, C, 2)
    nodes       (T, C, 4)
    edge_index  (2, E)      E = C (C - 1)
    edges       (T, E, 5)
    edge_mask   (T, E)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from watchdog.core.episode import Episode


def edge_index(C: int) -> np.ndarray:
    """(2, C (C-1)) int64 ``(source j, target i)`` for all ordered pairs, grouped by target i."""
    i, j = np.nonzero(~np.eye(C, dtype=bool))  # row-major: i-major order
    return np.stack([j, i]).astype(np.int64)


def node_features(positions: np.ndarray) -> np.ndarray:
    """(T, C, 2) -> (T, C, 4) ``[p, p_t - p_{t-1}]``, zero velocity at the first step."""
    vel = np.diff(positions, axis=0, prepend=positions[:1])  # (T, C, 2)
    return np.concatenate([positions, vel], axis=-1)


def edge_features(positions: np.ndarray) -> np.ndarray:
    """(T, C, 2) -> (T, E, 5) ``[o^x, o^y, d, cos θ, sin θ]`` in :func:`edge_index` order."""
    C = positions.shape[1]
    src, dst = edge_index(C)
    o = positions[:, src] - positions[:, dst]  # (T, E, 2): o_ij = p_j - p_i
    d = np.linalg.norm(o, axis=-1)  # (T, E)
    safe = np.where(d > 0, d, 1.0)
    cos = np.where(d > 0, o[..., 0] / safe, 1.0)
    sin = np.where(d > 0, o[..., 1] / safe, 0.0)
    return np.concatenate([o, d[..., None], cos[..., None], sin[..., None]], axis=-1)


@dataclass(frozen=True)
class GraphSequence:
    """The graph sequence {G_t} of one episode (NumPy, no torch needed)."""

    nodes: np.ndarray  # (T, C, 4)
    edge_index: np.ndarray  # (2, E)
    edges: np.ndarray  # (T, E, 5)
    node_mask: np.ndarray  # (T, C)
    edge_mask: np.ndarray  # (T, E)

    @property
    def T(self) -> int:
        return int(self.nodes.shape[0])

    def to_pyg(self, t: int) -> Any:
        """Graph ``t`` as a ``torch_geometric.data.Data`` (x, edge_index, edge_attr, masks)."""
        import torch
        from torch_geometric.data import Data

        return Data(
            x=torch.as_tensor(self.nodes[t], dtype=torch.float32),
            edge_index=torch.as_tensor(self.edge_index),
            edge_attr=torch.as_tensor(self.edges[t], dtype=torch.float32),
            node_mask=torch.as_tensor(self.node_mask[t]),
            edge_mask=torch.as_tensor(self.edge_mask[t]),
        )


def build_graphs(positions: np.ndarray, valid: np.ndarray) -> GraphSequence:
    """Graph sequence from (T, C, 2) forward-filled positions and (T, C) validity."""
    positions = np.asarray(positions, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    C = positions.shape[1]
    ei = edge_index(C)
    return GraphSequence(
        nodes=node_features(positions),
        edge_index=ei,
        edges=edge_features(positions),
        node_mask=valid,
        edge_mask=valid[:, ei[0]] & valid[:, ei[1]],
    )


def episode_graphs(episode: Episode, normalized: bool = True) -> GraphSequence:
    """Graph sequence of an episode, on image-normalised coordinates by default (B.2)."""
    pos = episode.normalized_positions if normalized else episode.positions
    return build_graphs(pos, episode.valid)
