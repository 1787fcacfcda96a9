import numpy as np
import torch

from conductor.perception.grid import BevGrid
from conductor.perception.networks import scatter
from conductor.perception.pillars import pillarize

GRID = BevGrid(half_extent=2.0, voxel=1.0, z_min=-1.0, z_max=3.0, max_points=2, stride=1)


def test_pillar_features_against_a_hand_computed_grid():
    # 4x4 grid of 1 m cells over [-2, 2); cell (row, col) = (floor(y+2), floor(x+2)).
    xyz = np.array(
        [
            [-1.5, -1.5, 0.0],  # cell (0, 0)
            [-1.3, -1.7, 1.0],  # cell (0, 0)
            [-1.9, -1.1, 2.0],  # cell (0, 0): third point, dropped (max_points 2)
            [1.2, 0.4, 0.5],  # cell (2, 3)
            [5.0, 0.0, 0.0],  # outside the grid
            [0.5, 0.5, 3.5],  # above z_max
        ],
        np.float32,
    )
    inten = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6], np.float32)
    p = pillarize(xyz, inten, GRID)
    np.testing.assert_array_equal(p.cells, [0 * 4 + 0, 2 * 4 + 3])
    np.testing.assert_array_equal(p.counts, [2, 1])
    f = p.features
    np.testing.assert_allclose(f[0, 0, :4], [-1.5, -1.5, 0.0, 0.1])
    np.testing.assert_allclose(f[0, 1, :4], [-1.3, -1.7, 1.0, 0.2])
    np.testing.assert_allclose(f[0, 0, 4:7], [-0.1, 0.1, -0.5], atol=1e-6)  # minus pillar mean
    np.testing.assert_allclose(f[0, 0, 7:9], [0.0, 0.0], atol=1e-6)  # cell centre (-1.5, -1.5)
    np.testing.assert_allclose(f[0, 1, 7:9], [0.2, -0.2], atol=1e-6)
    np.testing.assert_allclose(f[1, 0, 7:9], [-0.3, -0.1], atol=1e-6)  # centre (1.5, 0.5)
    np.testing.assert_array_equal(f[1, 1], 0.0)  # padding


def test_scatter_places_pillars_on_their_cells():
    p = pillarize(np.array([[1.2, 0.4, 0.5]], np.float32), np.ones(1, np.float32), GRID)
    feats = torch.arange(3, dtype=torch.float32)[None, :] + 1.0  # (1 pillar, 3 channels)
    canvas = scatter(feats, torch.from_numpy(p.cells), GRID.size)
    assert canvas.shape == (3, 4, 4)
    np.testing.assert_array_equal(canvas[:, 2, 3].numpy(), [1.0, 2.0, 3.0])
    assert float(canvas.sum()) == 6.0


def test_empty_cloud():
    p = pillarize(np.zeros((0, 3), np.float32), np.zeros(0, np.float32), GRID)
    assert len(p) == 0 and p.features.shape == (0, 2, 10)


def _pillars_by_loop(xyz, inten, grid):
    """Each cell's points in input order, at most max_points: the pillars a plain loop
    over the cells builds (cells, counts, the kept points' x, y, z, intensity)."""
    col = np.floor((xyz[:, 0] + grid.half_extent) / grid.voxel).astype(np.int64)
    row = np.floor((xyz[:, 1] + grid.half_extent) / grid.voxel).astype(np.int64)
    cells: dict[int, list[int]] = {}
    for i in range(len(xyz)):
        inside = 0 <= col[i] < grid.size and 0 <= row[i] < grid.size
        if inside and grid.z_min <= xyz[i, 2] < grid.z_max:
            cells.setdefault(int(row[i] * grid.size + col[i]), []).append(i)
    order = sorted(cells)
    kept = [cells[c][: grid.max_points] for c in order]
    return order, [len(k) for k in kept], kept


def test_pillars_keep_each_cells_first_points_in_input_order_on_small_and_large_grids():
    """Both sort paths (cell indices in 16 bits, and a grid with more cells than that)
    group the points as the per-cell loop does."""
    rng = np.random.default_rng(7)
    for grid in (
        BevGrid(half_extent=4.0, voxel=1.0, max_points=3, stride=1),  # 64 cells
        BevGrid(half_extent=13.0, voxel=0.1, max_points=3, stride=1),  # 67,600 cells
    ):
        n = 4000
        xyz = rng.uniform(-grid.half_extent * 1.1, grid.half_extent * 1.1, (n, 3))
        xyz[:, 2] = rng.uniform(-1.0, 5.0, n)
        xyz[n // 2 :, :2] = xyz[: n // 2, :2].round(0)  # many points share a cell
        xyz = xyz.astype(np.float32)
        inten = rng.uniform(0, 1, n).astype(np.float32)
        p = pillarize(xyz, inten, grid)
        cells, counts, kept = _pillars_by_loop(xyz, inten, grid)
        np.testing.assert_array_equal(p.cells, cells)
        np.testing.assert_array_equal(p.counts, counts)
        assert max(counts) == grid.max_points  # some cell overflowed
        for k, idx in enumerate(kept):
            np.testing.assert_array_equal(p.features[k, : len(idx), :3], xyz[idx])
            np.testing.assert_array_equal(p.features[k, : len(idx), 3], inten[idx])
