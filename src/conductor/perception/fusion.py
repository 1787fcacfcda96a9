"""Edge fusion in the RSU frame: warp each contributor's map, attend across agents.

``warp`` moves (K, C, H, W) agent maps into the RSU grid with ``affine_grid`` +
``grid_sample`` from the pairwise pose (bilinear, zeros outside). ``attention_fuse``
is Where2comm's per-cell attention with the RSU row as the query, made
confidence-aware: at each cell, weights softmax(<f_rsu, f_k>/√C + β·logit ψ_k) over
the agents that have data there, where ψ_k is agent k's own (transmitted) PSM and β
one learned scalar. Without the confidence term an object that one CAV sees and the
RSU does not is averaged with every other contributor's empty features there and
fades (measured: ``docs/decisions/2026-12-12-confidence-attention.md``). One call
fuses any K from 1 to 32; the cost is linear in K.

At the edge the same attention runs as a streaming (online-softmax) reduction over
chunks of agents (``OnlineAttention``): the working set stays a few agents' maps
whatever K is, so the cost per agent does not jump once K maps outgrow the CPU's
caches and the allocator's reuse (measured: ``docs/benchmarks.md``). Training keeps
the batched form, which autograd needs.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from conductor.core.geometry import invert_pose
from conductor.perception.grid import BevGrid, ground_aligned


def pairwise_theta(agent_pose: np.ndarray, rsu_pose: np.ndarray, grid: BevGrid) -> np.ndarray:
    """(2, 3) affine_grid matrix: RSU-grid normalized coords -> agent-grid ones.

    Both grids are the same square BEV grid centred on each agent's ground-aligned
    frame, with x along columns and y along rows.
    """
    rsu_to_agent = invert_pose(ground_aligned(agent_pose)) @ ground_aligned(rsu_pose)
    theta = np.zeros((2, 3), np.float32)
    theta[:, :2] = rsu_to_agent[:2, :2]
    theta[:, 2] = rsu_to_agent[:2, 3] / grid.half_extent
    return theta


# How a contributor's map is resampled on the RSU grid: "bilinear" (the shipped
# weights' training; blends neighbouring cells' feature vectors) or "nearest" (each RSU
# cell takes the one contributor cell its centre falls in, so a single view's object
# signature arrives whole; decisions/2026-12-24-grid-lattice.md).
WARP_SAMPLINGS = ("bilinear", "nearest")


def warp(maps: torch.Tensor, thetas: torch.Tensor, sampling: str = "bilinear") -> torch.Tensor:
    """(K, C, H, W) maps, (K, 2, 3) thetas -> maps resampled on the RSU grid."""
    grid = F.affine_grid(thetas, list(maps.shape), align_corners=False)
    return F.grid_sample(maps, grid, mode=sampling, padding_mode="zeros", align_corners=False)


PSM_FLOOR = 1.0 / 255.0  # the codec's PSM quantum: logits stay within ±5.5


def confidence_logit(psm: torch.Tensor) -> torch.Tensor:
    """logit ψ of (K, H, W) PSM probabilities (max over anchors), clamped to the quantum."""
    return torch.logit(psm.clamp(PSM_FLOOR, 1.0 - PSM_FLOOR))


def attention_fuse(
    warped: torch.Tensor, valid: torch.Tensor, bias: torch.Tensor | None = None
) -> torch.Tensor:
    """(K, C, H, W) warped features, (K, H, W) bool validity -> (C, H, W).

    Row 0 is the RSU (the query). ``bias`` (K, H, W) is added to the attention
    logits (β·logit ψ_k). Agents without data at a cell take no part there; where no
    agent has data the output is the RSU's (zero) features.
    """
    k, c, _, _ = warped.shape
    query = warped[0:1]
    scores = (warped * query).sum(dim=1) / float(np.sqrt(c))  # (K, H, W)
    if bias is not None:
        scores = scores + bias
    valid = valid.clone()
    valid[0] |= ~valid.any(dim=0)
    scores = scores.masked_fill(~valid, float("-inf"))
    weights = torch.softmax(scores, dim=0)
    return (weights[:, None] * warped).sum(dim=0)


class OnlineAttention:
    """``attention_fuse`` computed chunk by chunk over agents (equal up to float error).

    Feed the RSU chunk first (its first row is the query), then any further chunks;
    ``result()`` returns the (C, H, W) fused map. Keeps a running per-cell maximum,
    softmax denominator and weighted sum (the log-sum-exp trick).
    """

    def __init__(self) -> None:
        self.query: torch.Tensor | None = None
        self._max: torch.Tensor | None = None
        self._den: torch.Tensor | None = None
        self._acc: torch.Tensor | None = None

    def add(
        self, warped: torch.Tensor, valid: torch.Tensor, bias: torch.Tensor | None = None
    ) -> None:
        """(k, C, H, W) warped features, (k, H, W) validity and optional logit bias of
        the next agents."""
        if self.query is None:
            self.query = warped[0].clone()
            c, h, w = self.query.shape
            self._max = torch.full((h, w), float("-inf"))
            self._den = torch.zeros(h, w)
            self._acc = torch.zeros(c, h, w)
        assert self._max is not None and self._den is not None and self._acc is not None
        scale = 1.0 / float(np.sqrt(self.query.shape[0]))
        scores = (warped * self.query).sum(dim=1) * scale
        if bias is not None:
            scores = scores + bias
        scores = scores.masked_fill(~valid, float("-inf"))
        new_max = torch.maximum(self._max, scores.max(dim=0).values)
        seen = torch.isfinite(new_max)
        ref = torch.where(seen, new_max, torch.zeros_like(new_max))
        keep = torch.where(seen, torch.exp(self._max - ref), torch.zeros_like(ref))
        e = torch.exp(scores - ref)  # 0 where invalid
        self._den = self._den * keep + e.sum(dim=0)
        self._acc = self._acc * keep + (e[:, None] * warped).sum(dim=0)
        self._max = new_max

    def result(self) -> torch.Tensor:
        if self.query is None or self._den is None or self._acc is None:
            raise ValueError("OnlineAttention.result() before any agent was added")
        seen = self._den > 0
        fused = self._acc / torch.where(seen, self._den, torch.ones_like(self._den))
        return torch.where(seen[None], fused, self.query)
