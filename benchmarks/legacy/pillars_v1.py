"""Pillar voxelization before the sixteenth session (benchmark reference only):
per-pillar sums with ``np.add.at`` and ten scattered feature writes."""

from __future__ import annotations

import numpy as np

from conductor.perception.grid import BevGrid
from conductor.perception.pillars import N_FEATURES, Pillars


def pillarize(xyz: np.ndarray, intensity: np.ndarray, grid: BevGrid) -> Pillars:
    """Group (N, 3) ground-aligned points into pillars of ``grid``."""
    size = grid.size
    col = np.floor((xyz[:, 0] + grid.half_extent) / grid.voxel).astype(np.int64)
    row = np.floor((xyz[:, 1] + grid.half_extent) / grid.voxel).astype(np.int64)
    keep = (
        (col >= 0)
        & (col < size)
        & (row >= 0)
        & (row < size)
        & (xyz[:, 2] >= grid.z_min)
        & (xyz[:, 2] < grid.z_max)
    )
    if not keep.any():
        return Pillars(
            np.zeros((0, grid.max_points, N_FEATURES), np.float32),
            np.zeros(0, np.int32),
            np.zeros(0, np.int64),
        )
    pts = xyz[keep].astype(np.float32)
    inten = intensity[keep].astype(np.float32)
    cell = row[keep] * size + col[keep]
    order = np.argsort(cell, kind="stable")
    cell = cell[order]
    pts = pts[order]
    inten = inten[order]
    cells, start, counts = np.unique(cell, return_index=True, return_counts=True)
    pillar = np.repeat(np.arange(len(cells)), counts)
    rank = np.arange(len(cell)) - start[pillar]
    kept = rank < grid.max_points
    pillar, rank, pts, inten = pillar[kept], rank[kept], pts[kept], inten[kept]
    n_kept = np.minimum(counts, grid.max_points)
    mean = np.zeros((len(cells), 3), np.float64)
    np.add.at(mean, pillar, pts)
    mean /= n_kept[:, None]
    centre_x = -grid.half_extent + ((cells % size) + 0.5) * grid.voxel
    centre_y = -grid.half_extent + ((cells // size) + 0.5) * grid.voxel
    feats = np.zeros((len(cells), grid.max_points, N_FEATURES), np.float32)
    feats[pillar, rank, 0:3] = pts
    feats[pillar, rank, 3] = inten
    feats[pillar, rank, 4:7] = pts - mean[pillar]
    feats[pillar, rank, 7] = pts[:, 0] - centre_x[pillar]
    feats[pillar, rank, 8] = pts[:, 1] - centre_y[pillar]
    feats[pillar, rank, 9] = pts[:, 2] - (grid.z_min + grid.z_max) / 2
    return Pillars(feats, n_kept.astype(np.int32), cells.astype(np.int64))
