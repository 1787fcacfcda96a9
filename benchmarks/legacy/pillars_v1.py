"""Pillar voxelization before the sixteenth session (benchmark reference only):
per-pillar sums with ``np.add.at`` and ten scattered feature writes."""

from __future__ import annotations

import numpy as np

from conductor.perception.grid import BevGrid
from conductor.perception.pillars import N_FEATURES, Pillars, binned_points, empty_pillars


def pillarize(xyz: np.ndarray, intensity: np.ndarray, grid: BevGrid) -> Pillars:
    """Group (N, 3) ground-aligned points into pillars of ``grid``."""
    binned = binned_points(xyz, intensity, grid)  # the binning both versions share
    if binned is None:
        return empty_pillars(grid)
    pts, inten, cell = binned
    size = grid.size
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
