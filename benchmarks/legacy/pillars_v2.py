"""Pillar voxelization as the forty-second session shipped it, kept for
``bench_pillars.py``: the kept points' cell indices sorted as int64 (numpy's stable
merge sort) and the points gathered twice (the mask, then the order). Today's sorts
16-bit keys (a radix sort, the same order) and gathers once."""

from __future__ import annotations

import numpy as np

from conductor.perception.grid import BevGrid
from conductor.perception.pillars import N_FEATURES, Pillars, empty_pillars


def binned_points(
    xyz: np.ndarray, intensity: np.ndarray, grid: BevGrid
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The points inside ``grid`` (float32 xyz, intensity) and their flat cell index,
    sorted by cell (stable: input order within a cell); None when no point is inside."""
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
        return None
    cell = row[keep] * size + col[keep]
    order = np.argsort(cell, kind="stable")
    pts = xyz[keep].astype(np.float32)[order]
    inten = intensity[keep].astype(np.float32)[order]
    return pts, inten, cell[order]


def pillarize(xyz: np.ndarray, intensity: np.ndarray, grid: BevGrid) -> Pillars:
    """Group (N, 3) ground-aligned points into pillars of ``grid``."""
    binned = binned_points(xyz, intensity, grid)
    if binned is None:
        return empty_pillars(grid)
    pts, inten, cell = binned
    size = grid.size
    start = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])  # cell is sorted
    cells = cell[start]
    counts = np.diff(np.r_[start, len(cell)])
    pillar = np.repeat(np.arange(len(cells)), counts)
    rank = np.arange(len(cell)) - start[pillar]
    kept = rank < grid.max_points
    pillar, rank, pts, inten = pillar[kept], rank[kept], pts[kept], inten[kept]
    n_kept = np.minimum(counts, grid.max_points)
    sums = np.stack(  # per-pillar sums in input order (as np.add.at, ~10x faster)
        [np.bincount(pillar, weights=pts[:, k], minlength=len(cells)) for k in range(3)], axis=1
    ).astype(np.float64)
    mean = sums / n_kept[:, None]
    centre_x = -grid.half_extent + ((cells % size) + 0.5) * grid.voxel
    centre_y = -grid.half_extent + ((cells // size) + 0.5) * grid.voxel
    per_point = np.empty((len(pts), N_FEATURES), np.float32)
    per_point[:, 0:3] = pts
    per_point[:, 3] = inten
    per_point[:, 4:7] = pts - mean[pillar]
    per_point[:, 7] = pts[:, 0] - centre_x[pillar]
    per_point[:, 8] = pts[:, 1] - centre_y[pillar]
    per_point[:, 9] = pts[:, 2] - (grid.z_min + grid.z_max) / 2
    feats = np.zeros((len(cells), grid.max_points, N_FEATURES), np.float32)
    feats[pillar, rank] = per_point
    return Pillars(feats, n_kept.astype(np.int32), cells.astype(np.int64))
