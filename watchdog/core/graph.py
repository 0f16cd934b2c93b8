"""The graph stage (paper §3.1, B.2): entity nodes, the edge set, the edge attributes.

This module is the one graph builder. GnnT's spatial encoder calls it on torch tensors, once
per batch of frames (:meth:`watchdog.detectors.gnnt.model.GnnTNet.spatial`); the NumPy view of
a whole episode (:func:`build_graphs`, :func:`episode_graphs`) and the tests call the same
functions on arrays. Each formula is written once, with the operations NumPy and torch share
(``where``, ``concatenate``, ``linalg.vector_norm``, indexing), in the namespace of its input
(:func:`array_namespace`), so there is no torch twin to keep in step. This module never imports
torch itself (``watchdog.core`` does not depend on the ``gnn`` extra).

Per frame t, over C entities (the end effector included):

* **Nodes** ``x_{i,t} = [p_{i,t} · v_{i,t} ‖ v_{i,t}]`` (:func:`node_features`). Departures:
  §3.1 also lists the velocity ``p_t − p_{t−1}``; B.2's node input ``v⁰ = [(x + ε) ‖ e]``
  has none (the Transformer sees the window of positions, and a velocity would read the
  placeholder of a step where the entity was missing). The validity ``v`` is an explicit
  input and an unobserved entity's position is zeroed, so the causal placeholder of
  :func:`~watchdog.core.episode.forward_fill` never reaches a model as if it were observed.
  GnnT appends its learned class embedding ``e_i`` (B.2) to these features.
* **Edges**: all ordered pairs ``i != j`` (:func:`full_edge_index`, §3.1), or, for the
  random-edges ablation (A.2), ``C (C − 1)`` pairs drawn uniformly from V × V with a fixed
  seed (:func:`random_edge_index`); :func:`edge_set` picks one by name.
* **Edge attributes** ``e_{ij,t} = [o^x, o^y, d, cos θ, sin θ]`` with ``o_ij = p_j − p_i``,
  ``d = |o_ij|`` and ``θ = atan2(o^y, o^x)`` (§3.1, the ``edge_dim = 5`` of B.2's EGAT); for
  coincident points (d = 0) we set ``θ = 0`` so that ``cos² + sin² = 1`` still holds
  (:func:`edge_features`).
* **Edge mask**: a relation counts only where both endpoints are valid (:func:`edge_mask`).
  The topology stays fixed (windows stay batchable); a model drops masked relations when it
  builds the graph of a batch (:func:`batch_edges`).

Edge direction follows PyTorch Geometric's message-passing convention: ``edge_index[:, e] =
(source, target) = (j, i)``, so node ``i`` aggregates messages from its neighbours ``j`` and the
attribute of that edge is ``o_ij``, the neighbour's offset as seen from the receiver.

The unordered pairs ``i < j`` (:func:`entity_pairs`) are the relations of GnnT's edge-consistency
loss and of the pair term of its score (B.2 "Hypothesis"), which compare predicted and observed
pair distances: they index the same entity pairs, not the message-passing edges.

Shapes::

    positions   (..., C, 2)   a frame, or (T, C, 2) an episode, (G, C, 2) a batch of frames
    valid       (..., C)      bool
    nodes       (..., C, 3)
    edge_index  (2, E)        E = C (C - 1) for both edge sets
    edges       (..., E, 5)
    edge_mask   (..., E)
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from watchdog.core.episode import Episode

#: Size of an edge attribute ``[o^x, o^y, d, cos θ, sin θ]`` (B.2: EGAT with ``edge_dim = 5``).
EDGE_DIM = 5
EDGE_SETS = ("full", "random")


# ----------------------------------------------------------------------------- topology
def full_edge_index(C: int) -> np.ndarray:
    """(2, C (C-1)) int64 ``(source j, target i)`` for all ordered pairs, grouped by target i."""
    i, j = np.nonzero(~np.eye(C, dtype=bool))  # row-major: i-major order
    return np.stack([j, i]).astype(np.int64)


def random_edge_index(C: int, seed: int) -> np.ndarray:
    """(2, C (C-1)) int64 pairs drawn uniformly from V × V (paper A.2), fixed by ``seed``.

    Self-loops and repeated pairs may occur, as in a uniform draw; at C = 1 one pair is drawn.
    """
    rng = np.random.default_rng([seed, 11])
    E = C * (C - 1)
    return rng.integers(0, C, size=(2, max(E, 1)))


def edge_set(C: int, kind: str = "full", seed: int = 0) -> np.ndarray:
    """(2, E) the edge set ``kind`` ("full" or "random", :data:`EDGE_SETS`) over C entities."""
    if kind == "full":
        return full_edge_index(C)
    if kind == "random":
        return random_edge_index(C, seed)
    raise ValueError(f"edge set must be one of {EDGE_SETS}, got {kind!r}")


@functools.lru_cache(maxsize=64)
def entity_pairs(C: int) -> tuple[np.ndarray, np.ndarray]:
    """Unordered entity pairs ``i < j``, two (C (C-1) / 2,) read-only int arrays (cached)."""
    i, j = np.triu_indices(C, k=1)
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


# ----------------------------------------------------------------------------- formulas
def array_namespace(x: Any) -> ModuleType:
    """The array module of ``x``: ``torch`` for a torch tensor, NumPy otherwise.

    torch is looked up among the loaded modules (a tensor exists, so it is loaded), never
    imported here.
    """
    if not isinstance(x, np.ndarray) and type(x).__module__.partition(".")[0] == "torch":
        return sys.modules["torch"]
    return np


def _vector_norm(xp: ModuleType, x: Any) -> Any:
    """Euclidean norm over the last axis (``vector_norm``; NumPy < 2 has ``norm`` only)."""
    norm = getattr(xp.linalg, "vector_norm", None) or xp.linalg.norm
    return norm(x, axis=-1)


def node_features(positions: Any, valid: Any) -> Any:
    """(..., C, 2) positions, (..., C) validity -> (..., C, 3) ``[p · v ‖ v]`` (module docstring).

    Same array type and dtype as ``positions``.
    """
    xp = array_namespace(positions)
    v = valid[..., None]
    one = xp.ones_like(positions[..., :1])
    flag = xp.where(v, one, xp.zeros_like(one))  # (..., C, 1) validity in the dtype of p
    return xp.concatenate([xp.where(v, positions, 0.0), flag], axis=-1)


def edge_features(positions: Any, edge_index: Any | None = None) -> Any:
    """(..., C, 2) -> (..., E, 5) ``[o^x, o^y, d, cos θ, sin θ]`` along ``edge_index``.

    ``o = p_source − p_target`` (``o_ij = p_j − p_i`` for the edge j -> i); ``edge_index``
    (2, E) defaults to :func:`full_edge_index`. Same array type and dtype as ``positions``.
    """
    xp = array_namespace(positions)
    if edge_index is None:
        edge_index = full_edge_index(positions.shape[-2])
    src, dst = edge_index[0], edge_index[1]
    o = positions[..., src, :] - positions[..., dst, :]  # (..., E, 2)
    d = _vector_norm(xp, o)  # (..., E)
    nonzero = d > 0
    safe = xp.where(nonzero, d, xp.ones_like(d))
    cos = xp.where(nonzero, o[..., 0] / safe, xp.ones_like(d))  # θ = 0 where d = 0
    sin = xp.where(nonzero, o[..., 1] / safe, xp.zeros_like(d))
    return xp.concatenate([o, d[..., None], cos[..., None], sin[..., None]], axis=-1)


def edge_mask(valid: Any, edge_index: Any) -> Any:
    """(..., C) validity -> (..., E): both endpoints of the edge are valid."""
    return valid[..., edge_index[0]] & valid[..., edge_index[1]]


def batch_edges(
    positions: Any, valid: Any, edge_index: Any, *, attributes: bool = True
) -> tuple[Any, Any | None]:
    """The edges of G frames as one graph (their disjoint union), masked relations dropped.

    Node ``i`` of frame ``g`` is node ``g · C + i`` of the union (the row of
    ``nodes.reshape(G * C, -1)``), the layout PyTorch Geometric batches graphs in.

    Shapes::

        positions (G, C, 2), valid (G, C), edge_index (2, E)
        -> edge_index (2, E'), edge attributes (E', 5) (None unless ``attributes``),
           E' = the number of unmasked edges over all frames (frame-major)
    """
    xp = array_namespace(positions)
    G, C = valid.shape
    src, dst = edge_index[0], edge_index[1]
    device = {"device": positions.device} if hasattr(positions, "device") else {}
    offs = xp.arange(G, **device)[:, None] * C  # (G, 1) first node of each frame
    union = xp.stack([(src[None] + offs).reshape(-1), (dst[None] + offs).reshape(-1)])
    attr = edge_features(positions, edge_index).reshape(-1, EDGE_DIM) if attributes else None
    keep = edge_mask(valid, edge_index).reshape(-1)  # drop relations to missing entities
    if not bool(keep.all()):
        union = union[:, keep]
        attr = attr[keep] if attr is not None else None
    return union, attr


# ----------------------------------------------------------------------------- episodes
@dataclass(frozen=True)
class GraphSequence:
    """The graph sequence {G_t} of one episode (NumPy, no torch needed)."""

    nodes: np.ndarray  # (T, C, 3)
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


def build_graphs(
    positions: np.ndarray, valid: np.ndarray, edge_index: np.ndarray | None = None
) -> GraphSequence:
    """Graph sequence from (T, C, 2) positions and (T, C) validity.

    ``edge_index`` (2, E) defaults to all ordered pairs (:func:`edge_set` gives the others).
    """
    positions = np.asarray(positions, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    ei = full_edge_index(positions.shape[1]) if edge_index is None else np.asarray(edge_index)
    return GraphSequence(
        nodes=node_features(positions, valid),
        edge_index=ei,
        edges=edge_features(positions, ei),
        node_mask=valid,
        edge_mask=edge_mask(valid, ei),
    )


def episode_graphs(episode: Episode, normalized: bool = True) -> GraphSequence:
    """Graph sequence of an episode, on image-normalised coordinates by default (B.2)."""
    pos = episode.normalized_positions if normalized else episode.positions
    return build_graphs(pos, episode.valid)
