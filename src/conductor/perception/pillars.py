"""Pillar voxelization in numpy (no spconv, no compiled extensions).

Each point becomes 10 features: x, y, z, intensity, offsets from the mean of its
pillar's points, and x/y/z offsets from the pillar's centre (PointPillars with
absolute coordinates, as OpenCOOD's PillarVFE). At most ``max_points`` points per
pillar are kept, in input order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from conductor.perception.grid import BevGrid

N_FEATURES = 10


@dataclass(frozen=True)
class Pillars:
    """features: (P, max_points, 10) float32; counts: (P,) int32; cells: (P,) int64
    flat cell index row * size + col of each pillar."""

    features: np.ndarray
    counts: np.ndarray
    cells: np.ndarray

    def __len__(self) -> int:
        return int(self.cells.shape[0])


def empty_pillars(grid: BevGrid) -> Pillars:
    return Pillars(
        np.zeros((0, grid.max_points, N_FEATURES), np.float32),
        np.zeros(0, np.int32),
        np.zeros(0, np.int64),
    )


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
    inside = np.flatnonzero(keep)
    if inside.size == 0:
        return None
    cell = row[inside] * size + col[inside]
    # A stable sort is one order whatever the algorithm: on cell indices that fit in 16
    # bits numpy runs it as a radix sort (≈ 4x faster than on int64 for a sweep).
    order = np.argsort(cell.astype(np.uint16) if size * size <= 1 << 16 else cell, kind="stable")
    take = inside[order]  # one gather of the kept points, in cell order
    pts = xyz[take].astype(np.float32, copy=False)
    inten = intensity[take].astype(np.float32, copy=False)
    return pts, inten, cell[order]


def pillarize(xyz: np.ndarray, intensity: np.ndarray, grid: BevGrid) -> Pillars:
    """Group (N, 3) ground-aligned points into pillars of ``grid``."""
    return pillars_of(binned_points(xyz, intensity, grid), grid)


def pillars_of(binned: tuple[np.ndarray, np.ndarray, np.ndarray] | None, grid: BevGrid) -> Pillars:
    """The pillars of points already binned by :func:`binned_points`."""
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
