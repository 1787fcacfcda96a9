"""MTR-lite: a compact Motion Transformer (Shi et al., 2022) that trains on 2 CPU cores.

Same design as MTR, smaller: polyline encoders for agents (1 s of history) and lane
segments, a transformer encoder whose attention is *local* (each token attends to its
k nearest tokens), intention queries built from k-means intention points over
training endpoints, a decoder (query self-attention + cross-attention to the scene)
that outputs a bivariate-Gaussian trajectory per query with a mode logit, and
endpoint NMS down to six modes at inference. Everything is agent-centric; one call
predicts any number of agents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from conductor.prediction.data import AGENT_FEATURES, FUTURE, LANE_FEATURES, Batch


@dataclass(frozen=True)
class MTRConfig:
    d_model: int = 128
    heads: int = 4
    encoder_layers: int = 3
    decoder_layers: int = 3
    local_k: int = 16
    intention_points: int = 64
    modes: int = 6
    nms_distance: float = 2.5  # metres between kept endpoints
    future_steps: int = FUTURE


class PolylineEncoder(nn.Module):
    """Per-point MLP, max-pool over the valid points, then a projection."""

    def __init__(self, in_dim: int, d: int) -> None:
        super().__init__()
        self.point = nn.Sequential(
            nn.Linear(in_dim, d), nn.LayerNorm(d), nn.ReLU(), nn.Linear(d, d)
        )
        self.out = nn.Sequential(nn.ReLU(), nn.Linear(d, d))

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """x (..., P, F), valid (..., P) -> (..., d); zeros where nothing is valid."""
        h = self.point(x)
        h = h.masked_fill(~valid[..., None], float("-inf")).max(dim=-2).values
        h = torch.where(torch.isfinite(h), h, torch.zeros_like(h))
        return self.out(h)


def knn_mask(positions: torch.Tensor, valid: torch.Tensor, k: int) -> torch.Tensor:
    """(B, S, S) bool, True where attention is *not* allowed (beyond the k nearest)."""
    d = torch.cdist(positions, positions)
    d = d.masked_fill(~valid[:, None, :], float("inf"))
    k = min(k, d.shape[-1])
    nearest = d.topk(k, dim=-1, largest=False).indices
    allowed = torch.zeros_like(d, dtype=torch.bool).scatter_(-1, nearest, True)
    allowed &= valid[:, None, :]
    allowed |= torch.eye(d.shape[-1], dtype=torch.bool)[None]  # never an empty row
    return ~allowed


class MTRLite(nn.Module):
    intentions: torch.Tensor  # (Q, 2) intention points, a registered buffer

    def __init__(self, intention_points: np.ndarray, cfg: MTRConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or MTRConfig()
        c = self.cfg
        d = c.d_model
        self.agent_encoder = PolylineEncoder(AGENT_FEATURES, d)
        self.lane_encoder = PolylineEncoder(LANE_FEATURES, d)
        self.token_type = nn.Embedding(3, d)  # target, neighbour, lane
        self.position = nn.Sequential(nn.Linear(2, d), nn.ReLU(), nn.Linear(d, d))
        self.encoder = nn.ModuleList(
            nn.TransformerEncoderLayer(
                d, c.heads, 2 * d, dropout=0.0, batch_first=True, norm_first=True
            )
            for _ in range(c.encoder_layers)
        )
        self.register_buffer("intentions", torch.as_tensor(intention_points, dtype=torch.float32))
        self.query = nn.Sequential(nn.Linear(2, d), nn.ReLU(), nn.Linear(d, d))
        self.decoder = nn.ModuleList(
            nn.TransformerDecoderLayer(
                d, c.heads, 2 * d, dropout=0.0, batch_first=True, norm_first=True
            )
            for _ in range(c.decoder_layers)
        )
        self.traj_head = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, c.future_steps * 5))
        self.score_head = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, 1))

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns trajectories (B, Q, T, 5) [mu_x, mu_y, log_sx, log_sy, rho] and logits (B, Q)."""
        target, neighbours, lanes = batch["target"], batch["neighbours"], batch["lanes"]
        b = target.shape[0]
        t_valid = target[..., -1] > 0.5
        n_valid = neighbours[..., -1] > 0.5
        l_valid = lanes[..., -1] > 0.5
        agents = torch.cat([target[:, None], neighbours], dim=1)  # (B, 1+N, H, F)
        a_valid = torch.cat([t_valid[:, None], n_valid], dim=1)
        a_tok = self.agent_encoder(agents, a_valid)
        l_tok = self.lane_encoder(lanes, l_valid)
        tokens = torch.cat([a_tok, l_tok], dim=1)
        tok_valid = torch.cat([a_valid.any(-1), l_valid.any(-1)], dim=1)
        tok_valid[:, 0] = True
        # Reference positions: agents' last valid position, lanes' mean point.
        last = torch.clamp(a_valid.long().cumsum(-1).argmax(-1), min=0)  # index of last valid
        a_pos = torch.gather(agents[..., :2], 2, last[..., None, None].expand(-1, -1, 1, 2))[
            :, :, 0
        ]
        l_cnt = l_valid.sum(-1, keepdim=True).clamp(min=1)
        l_pos = (lanes[..., :2] * l_valid[..., None]).sum(-2) / l_cnt
        pos = torch.cat([a_pos, l_pos], dim=1)
        types = torch.cat(
            [
                torch.zeros(b, 1, dtype=torch.long),
                torch.ones(b, a_tok.shape[1] - 1, dtype=torch.long),
                torch.full((b, l_tok.shape[1]), 2, dtype=torch.long),
            ],
            dim=1,
        )
        x = tokens + self.token_type(types) + self.position(pos / 50.0)
        mask = knn_mask(pos, tok_valid, self.cfg.local_k)
        mask = mask.repeat_interleave(self.cfg.heads, dim=0)
        for layer in self.encoder:
            x = layer(x, src_mask=mask)
        q = self.query(self.intentions / 50.0)[None].expand(b, -1, -1)
        for layer in self.decoder:
            q = layer(q, x, memory_key_padding_mask=~tok_valid)
        traj = self.traj_head(q).reshape(b, q.shape[1], self.cfg.future_steps, 5)
        # Offsets are learned relative to the straight path to the intention point.
        frac = torch.linspace(1.0 / self.cfg.future_steps, 1.0, self.cfg.future_steps)
        anchor = self.intentions[None, :, None, :] * frac[None, None, :, None]
        mu = traj[..., :2] + anchor
        return torch.cat(
            [mu, traj[..., 2:4], torch.tanh(traj[..., 4:5]) * 0.5], dim=-1
        ), self.score_head(q)[..., 0]


def to_tensors(batch: Batch) -> dict[str, torch.Tensor]:
    return {
        "target": torch.from_numpy(batch.target),
        "neighbours": torch.from_numpy(batch.neighbours),
        "lanes": torch.from_numpy(batch.lanes),
    }


def gmm_nll(traj: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Bivariate-Gaussian NLL per sample, (B, T, 5) vs (B, T, 2), mean over valid steps."""
    dx = gt[..., 0] - traj[..., 0]
    dy = gt[..., 1] - traj[..., 1]
    log_sx = traj[..., 2].clamp(-3.0, 4.0)
    log_sy = traj[..., 3].clamp(-3.0, 4.0)
    rho = traj[..., 4]
    sx, sy = log_sx.exp(), log_sy.exp()
    one_m = (1 - rho**2).clamp(min=1e-4)
    z = (dx / sx) ** 2 + (dy / sy) ** 2 - 2 * rho * dx * dy / (sx * sy)
    nll = log_sx + log_sy + 0.5 * torch.log(one_m) + z / (2 * one_m)
    v = valid.float()
    return (nll * v).sum(-1) / v.sum(-1).clamp(min=1)


def endpoint_nms(
    trajectories: np.ndarray, probs: np.ndarray, modes: int, distance: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per agent, keep ``modes`` queries by probability with endpoints ≥ distance apart.

    trajectories (B, Q, T, 2), probs (B, Q) -> (B, modes, T, 2), (B, modes) renormalized.
    """
    b, q = probs.shape
    order = np.argsort(-probs, axis=1)
    ends = trajectories[:, :, -1, :]
    chosen = np.zeros((b, modes), dtype=np.int64)
    for i in range(b):
        picked: list[int] = []
        for j in order[i]:
            if all(np.hypot(*(ends[i, j] - ends[i, k])) >= distance for k in picked):
                picked.append(int(j))
            if len(picked) == modes:
                break
        for j in order[i]:  # too few distinct endpoints: fill with the next best
            if len(picked) == modes:
                break
            if int(j) not in picked:
                picked.append(int(j))
        chosen[i] = picked
    rows = np.arange(b)[:, None]
    p = probs[rows, chosen]
    return trajectories[rows, chosen], p / np.maximum(p.sum(axis=1, keepdims=True), 1e-9)
