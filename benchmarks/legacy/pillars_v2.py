"""Pillar voxelization as the forty-second session shipped it, kept for
``bench_pillars.py``: the kept points' cell indices sorted as int64 (numpy's stable
merge sort) and the points gathered twice (the mask, then the order). Today's sorts
16-bit keys (a radix sort, the same order) and gathers once."""

from __future__ import annotations

import numpy as np

from conductor.perception.grid import BevGrid
from conductor.perception.pillars import Pillars, pillars_of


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
    """Group (N, 3) ground-aligned points into pillars of ``grid`` (the grouping after
    the binning is today's)."""
    return pillars_of(binned_points(xyz, intensity, grid), grid)
