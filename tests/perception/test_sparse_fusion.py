import numpy as np
import pytest
import torch
import torch.nn.functional as F

from conductor.perception.sparse_fusion import reachable_cells, sampling_taps


def _random_theta(rng):
    yaw = rng.uniform(-np.pi, np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, rng.uniform(-0.6, 0.6)], [s, c, rng.uniform(-0.6, 0.6)]], np.float32)


@pytest.mark.parametrize("sampling", ["bilinear", "nearest"])
def test_taps_reproduce_grid_sample(sampling):
    rng = np.random.default_rng(0)
    h = w = 24
    src = torch.from_numpy(rng.normal(size=(3, h, w)).astype(np.float32))
    for _ in range(5):
        theta = _random_theta(rng)
        grid = F.affine_grid(torch.from_numpy(theta)[None], [1, 3, h, w], align_corners=False)
        expected = F.grid_sample(src[None], grid, sampling, "zeros", align_corners=False)[0]
        taps, weights = sampling_taps(theta, h, w, np.arange(h * w), sampling)
        padded = np.concatenate([src.numpy().reshape(3, -1), np.zeros((3, 1))], axis=1)
        got = (padded[:, taps] * weights[None]).sum(axis=2).reshape(3, h, w)
        np.testing.assert_allclose(got, expected.numpy(), atol=1e-5)


def test_reachable_cells_hold_every_cell_a_carried_cell_can_reach():
    rng = np.random.default_rng(1)
    h = w = 20
    for _ in range(20):
        theta = _random_theta(rng)
        cells = np.sort(rng.choice(h * w, size=15, replace=False))
        taps, weights = sampling_taps(theta, h, w, np.arange(h * w))
        touched = (np.isin(taps, cells) & (weights > 0)).any(axis=1)
        needed = set(np.flatnonzero(touched).tolist())
        near = reachable_cells(theta, h, w, cells)
        assert needed and needed <= set(near.tolist())
        assert len(near) <= 9 * len(cells)
    assert reachable_cells(theta, h, w, np.zeros(0, np.int64)).size == 0
