"""GnnT network (paper §3.2, B.2) and its ablations as switches of one module (A.1-A.4).

Pipeline per window of m graphs over C entities::

    v0 = [(x + ε)·v ‖ v ‖ e_class]              node input, (B, m, C, 3 + 16)        B.2*
    spatial: 2 × ELU(GATv2(edge_dim=5))          per frame, (B, m, C, d_h)           Eq. 1
             | "linear": W [x ‖ e] + b           Transformer-only / trajectory ablations
             | "raw": x                          plain-MLP ablation
    tokens + PE_time(τ) + PE_obj(i) + PE_global(t / T_max)                          Eq. 2
    temporal: TransformerEncoder over the m·C flattened tokens (batch-first)        B.2
              (its layers run as functions, the last one on the last C tokens only:
              watchdog.detectors.gnnt.encoder)
              | "mlp": per-entity MLP over the time-concatenated embeddings         A.3
              | "scene-mlp": MLP over the whole flattened window                     A.3
    head: last step's C tokens -> 2-layer ReLU MLP -> L future positions            B.2
          (+ a zuko normalizing flow over the mean last-step token, A.4)

The graph (nodes ``[x·v ‖ v]``, the edge set, the 5-d edge attributes, the mask of relations
to missing entities) is built by the graph stage, :mod:`watchdog.core.graph`, on the batch's
tensors: this module holds no copy of its formulas.

(*) Departure from B.2: validity v is an explicit input and the position of an unobserved
entity is zeroed, so the causal placeholder (:func:`~watchdog.core.episode.forward_fill`) of an
entity not yet seen, or held over a gap, never reaches the network as if it were observed.

The spatial stage is per frame, so a scorer computes it once per frame and gathers windows
(:meth:`GnnTNet.spatial` then :meth:`GnnTNet.temporal`), and the incremental stream caches it.

Shapes::

    pos       (B, m, C, 2)   image-normalised positions
    valid     (B, m, C)      bool
    progress  (B,)           t / T_max clipped to [0, 1]
    tokens    (B, C, d_h)    last-step tokens after the temporal encoder
    yhat      (B, L, C, 2)   predicted positions of steps t+1 .. t+L
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from watchdog.core.graph import EDGE_DIM, batch_edges, node_features
from watchdog.detectors.gnnt.encoder import encode_last, supports_layerwise
from watchdog.detectors.torch_detector import mlp, sinusoid

PROGRESS_SCALE = 1000.0  # PE_global(p) = sinusoid(p · 1000): fine steps of the episode progress


class GnnTNet(nn.Module):
    """The configurable GnnT network.

    Args:
        cfg: A ``watchdog.detectors.gnnt.detector.GnnTConfig``.
        classes: (C,) int64 entity class indices (for the 16-d class embedding).
        n_classes: Size of the class embedding table.
        edges: (2, E) the edge set of the graph stage (:func:`watchdog.core.graph.edge_set`:
            all ordered pairs, or the fixed random pairs of the random-edges ablation, A.2).
    """

    classes: torch.Tensor
    edge_index: torch.Tensor
    pe_time: torch.Tensor

    def __init__(
        self, cfg: Any, classes: torch.Tensor, n_classes: int, edges: torch.Tensor
    ) -> None:
        super().__init__()
        self.cfg = cfg
        C = int(classes.shape[0])
        self.C = C
        d = cfg.hidden
        self.register_buffer("classes", classes.to(torch.int64).clone())
        self.register_buffer("edge_index", edges.to(torch.int64).clone())
        self.class_emb = nn.Embedding(n_classes, cfg.class_dim) if cfg.spatial != "raw" else None
        in_dim = 3 + cfg.class_dim  # [x·v ‖ v ‖ e]
        self.convs = nn.ModuleList()
        self.proj: nn.Linear | None = None
        if cfg.spatial == "gat":
            from torch_geometric.nn import GATv2Conv

            edge_dim = EDGE_DIM if cfg.edge_features else None
            for k in range(cfg.gat_layers):
                self.convs.append(
                    GATv2Conv(
                        in_dim if k == 0 else d,
                        d // cfg.gat_heads,
                        heads=cfg.gat_heads,
                        concat=True,
                        edge_dim=edge_dim,
                        add_self_loops=True,
                    )
                )
        elif cfg.spatial == "linear":
            self.proj = nn.Linear(in_dim, d)
        token_dim = 3 if cfg.spatial == "raw" else d
        self.register_buffer("pe_time", sinusoid(torch.arange(cfg.window), d), persistent=False)
        self.entity_pe = nn.Embedding(C, d) if "entity" in cfg.pos_enc else None
        self.encoder: nn.TransformerEncoder | None = None
        self.time_mlp: nn.Sequential | None = None
        if cfg.temporal == "transformer":
            layer = nn.TransformerEncoderLayer(
                d,
                cfg.transformer_heads,
                dim_feedforward=cfg.ff_mult * d,
                dropout=cfg.dropout,
                batch_first=True,
            )
            self.encoder = nn.TransformerEncoder(
                layer, cfg.transformer_layers, enable_nested_tensor=False
            )
        elif cfg.temporal == "mlp":  # GNN-only (A.3): embeddings concatenated over time
            self.time_mlp = mlp([cfg.window * d, 2 * d, d])
        else:  # scene-mlp (A.3): the whole window flattened
            extra = 1 if "progress" in cfg.pos_enc else 0
            self.time_mlp = mlp([cfg.window * C * token_dim + extra, 2 * d * C, C * d])
        # The encoder's layers run as functions (watchdog.detectors.gnnt.encoder) when they can
        self.layerwise_encoder = self.encoder is not None and supports_layerwise(self.encoder)
        self.head = mlp([d, 2 * d, 2 * cfg.horizon])  # B.2: W1 (2d_h × d_h), W2 (2L × 2d_h)
        self.flow: nn.Module | None = None
        if cfg.head == "flow":
            import zuko

            self.flow = zuko.flows.MAF(
                d, transforms=cfg.flow_transforms, hidden_features=(cfg.flow_hidden,) * 2
            )

    # ------------------------------------------------------------ stages
    def spatial(self, pos: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Per-frame encoder: (G, C, 2), (G, C) -> (G, C, d_h) (or (G, C, 3) for "raw")."""
        cfg = self.cfg
        xv = node_features(pos, valid)  # [x·v ‖ v], the graph stage (watchdog.core.graph)
        if cfg.spatial == "raw":
            return xv
        G, C = pos.shape[:2]
        assert self.class_emb is not None
        emb = self.class_emb(self.classes)  # (C, 16)
        x = torch.cat([xv, emb.expand(G, C, -1)], dim=-1)  # v0 = [x·v ‖ v ‖ e] (B.2*)
        if self.proj is not None:
            return self.proj(x)
        # The G frames as one graph, relations to missing entities dropped (watchdog.core.graph)
        ei, ea = batch_edges(pos, valid, self.edge_index, attributes=cfg.edge_features)
        h = x.reshape(G * C, -1)
        for conv in self.convs:
            h = F.elu(conv(h, ei, ea))  # v^(l+1) = ELU(EGAT(v^(l), E_t))
        return h.reshape(G, C, -1)

    def temporal(
        self, h: torch.Tensor, progress: torch.Tensor, valid: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(B, m, C, d_s) window embeddings, (B,) progress -> (B, C, d_h) last-step tokens.

        ``valid`` (B, m, C): tokens of missing entities are not attended to (a window with no
        valid token attends to all of them).
        """
        cfg = self.cfg
        B, m, C, _ = h.shape
        if cfg.temporal == "scene-mlp":
            flat = h.reshape(B, -1)
            if "progress" in cfg.pos_enc:
                flat = torch.cat([flat, progress[:, None].to(flat.dtype)], dim=-1)
            assert self.time_mlp is not None
            return self.time_mlp(flat).reshape(B, C, -1)
        z = h
        if "time" in cfg.pos_enc:
            z = z + self.pe_time[:m, None, :]  # PE_time(τ)
        if self.entity_pe is not None:
            z = z + self.entity_pe.weight[None, None]  # PE_obj(i)
        if "progress" in cfg.pos_enc:
            pe = sinusoid(progress * PROGRESS_SCALE, z.shape[-1])  # PE_global(t / T_max)
            z = z + pe[:, None, None, :]
        if self.encoder is not None:
            pad = None
            if valid is not None and not bool(valid.all()):
                pad = ~valid.reshape(B, m * C)
                pad = pad & ~pad.all(dim=1, keepdim=True)
            tokens = z.reshape(B, m * C, -1)  # the m·C tokens, flattened (B.2)
            if self.layerwise_encoder:  # the last layer keeps the last C tokens (gnnt.encoder)
                return encode_last(self.encoder, tokens, pad, C)
            return self.encoder(tokens, src_key_padding_mask=pad)[:, -C:]
        assert self.time_mlp is not None
        return self.time_mlp(z.permute(0, 2, 1, 3).reshape(B, C, -1))

    def predict(self, tokens: torch.Tensor, last_pos: torch.Tensor) -> torch.Tensor:
        """(B, C, d_h) tokens, (B, C, 2) current positions -> (B, L, C, 2) future positions."""
        B, C, _ = tokens.shape
        out = self.head(tokens).reshape(B, C, self.cfg.horizon, 2).permute(0, 2, 1, 3)
        if self.cfg.residual:  # predict displacements from the current observation
            out = out + last_pos[:, None]
        return out

    def nll(self, tokens: torch.Tensor) -> torch.Tensor:
        """(B, C, d_h) -> (B,) negative log-likelihood of the scene latent (A.4, Eq. 4)."""
        assert self.flow is not None
        return -self.flow().log_prob(tokens.mean(dim=1))

    def forward(
        self,
        fpos: torch.Tensor,
        fvalid: torch.Tensor,
        inv: torch.Tensor,
        progress: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Windows given as distinct frames and an index -> (yhat, tokens).

        Shapes::

            fpos (F, C, 2), fvalid (F, C), inv (B, m) rows of fpos, progress (B,)
            -> yhat (B, L, C, 2), tokens (B, C, d_h)

        The spatial encoder runs once per distinct frame, however many windows share it.
        """
        h = self.spatial(fpos, fvalid)
        tokens = self.temporal(h[inv], progress, fvalid[inv])
        return self.predict(tokens, fpos[inv[:, -1]]), tokens
