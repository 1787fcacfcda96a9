import numpy as np

from conductor.perception import anchors as A
from conductor.perception.grid import BevGrid


def test_encode_decode_round_trip_over_full_circle():
    rng = np.random.default_rng(0)
    anchors = np.tile([[1.0, 2.0, 0.8, 4.6, 1.9, 1.6, 0.0]], (50, 1)).astype(np.float32)
    anchors[::2, 6] = np.pi / 2
    boxes = anchors.copy()
    boxes[:, :2] += rng.uniform(-1, 1, (50, 2))
    boxes[:, 3:6] *= rng.uniform(0.8, 1.5, (50, 3))
    boxes[:, 6] = rng.uniform(-np.pi, np.pi, 50)
    res = A.encode(boxes, anchors)
    out = A.decode(res, anchors, A.direction_bin(boxes[:, 6]))
    np.testing.assert_allclose(out[:, :6], boxes[:, :6], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.cos(out[:, 6] - boxes[:, 6]), 1.0, atol=1e-5)


def test_assign_marks_the_best_anchor_of_every_box():
    grid = BevGrid(half_extent=16.0, voxel=0.5)
    cfg = A.AnchorConfig()
    anchors = A.make_anchors(grid, cfg)
    gt = np.array(
        [[3.0, -2.0, 0.8, 4.6, 1.9, 1.6, 0.1], [-8.0, 5.0, 1.8, 8.5, 2.5, 3.6, 1.5]], np.float32
    )
    t = A.assign(anchors, gt, np.array([0, 2]), cfg)
    assert t.labels.shape == anchors.shape[:3]
    pos = t.labels == 1
    assert pos.sum() >= 2
    assert set(np.unique(t.classes[pos])) == {0, 2}
    assert (t.labels == 0).sum() > 0.9 * t.labels.size
