"""Edge fusion in the RSU frame: warp each contributor's map, attend across agents.

``warp`` moves (K, C, H, W) agent maps into the RSU grid with ``affine_grid`` +
``grid_sample`` from the pairwise pose (bilinear, zeros outside). ``attention_fuse``
is Where2comm's parameter-free per-cell attention with the RSU row as the query:
at each cell, weights softmax(<f_rsu, f_k>/√C) over the agents that have data
there. One call fuses any K from 1 to 32; the cost is linear in K.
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


def warp(maps: torch.Tensor, thetas: torch.Tensor) -> torch.Tensor:
    """(K, C, H, W) maps, (K, 2, 3) thetas -> maps resampled on the RSU grid."""
    grid = F.affine_grid(thetas, list(maps.shape), align_corners=False)
    return F.grid_sample(maps, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def attention_fuse(warped: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(K, C, H, W) warped features, (K, H, W) bool validity -> (C, H, W).

    Row 0 is the RSU (the query). Agents without data at a cell take no part there;
    where no agent has data the output is the RSU's (zero) features.
    """
    k, c, _, _ = warped.shape
    query = warped[0:1]
    scores = (warped * query).sum(dim=1) / float(np.sqrt(c))  # (K, H, W)
    valid = valid.clone()
    valid[0] |= ~valid.any(dim=0)
    scores = scores.masked_fill(~valid, float("-inf"))
    weights = torch.softmax(scores, dim=0)
    return (weights[:, None] * warped).sum(dim=0)
