import numpy as np
import pytest

from conductor.core.geometry import (
    bev_corners,
    bev_iou,
    box_corners,
    invert_pose,
    points_in_boxes,
    pose_matrix,
    pose_to_xyz_ypr,
    relative_pose,
    transform_boxes,
    transform_points,
    wrap_angle,
    yaw_of,
)


def test_pose_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, y, z = rng.uniform(-50, 50, 3)
        yaw, pitch, roll = rng.uniform(-np.pi, np.pi), rng.uniform(-1.2, 1.2), rng.uniform(-1, 1)
        pose = pose_matrix(x, y, z, yaw, pitch, roll)
        got = pose_to_xyz_ypr(pose)
        np.testing.assert_allclose(got, (x, y, z, yaw, pitch, roll), atol=1e-9)
        np.testing.assert_allclose(invert_pose(pose) @ pose, np.eye(4), atol=1e-12)


def test_relative_pose_maps_between_frames():
    a = pose_matrix(10.0, 5.0, 1.0, 0.3)
    b = pose_matrix(-4.0, 2.0, 2.0, -1.1)
    pts_a = np.array([[1.0, 2.0, 0.5], [-3.0, 0.0, 1.0]])
    world = transform_points(a, pts_a)
    np.testing.assert_allclose(
        transform_points(relative_pose(a, b), pts_a), transform_points(invert_pose(b), world)
    )


def test_transform_points_keeps_float32():
    pts = np.ones((3, 3), np.float32)
    assert transform_points(pose_matrix(1, 2, 3, 0.5), pts).dtype == np.float32


def test_wrap_angle():
    np.testing.assert_allclose(
        wrap_angle(np.array([np.pi + 0.1, -np.pi - 0.1, 0.2])), [-np.pi + 0.1, np.pi - 0.1, 0.2]
    )


def test_box_corners_axis_aligned():
    box = np.array([[1.0, 2.0, 1.0, 4.0, 2.0, 2.0, 0.0]], np.float32)
    corners = box_corners(box)[0]
    np.testing.assert_allclose(corners[:4, :2], [[3, 1], [3, 3], [-1, 3], [-1, 1]])
    np.testing.assert_allclose(corners[:4, 2], 0.0)
    np.testing.assert_allclose(corners[4:, 2], 2.0)


def test_bev_corners_rotated_quarter_turn():
    box = np.array([[0.0, 0.0, 0.0, 4.0, 2.0, 1.0, np.pi / 2]])
    np.testing.assert_allclose(
        bev_corners(box)[0], [[1, 2], [-1, 2], [-1, -2], [1, -2]], atol=1e-12
    )


def test_transform_boxes_adds_yaw():
    boxes = np.array([[1.0, 0.0, 0.5, 4.0, 2.0, 1.0, 0.1]], np.float32)
    out = transform_boxes(pose_matrix(0, 0, 0, np.pi / 2), boxes)
    np.testing.assert_allclose(out[0, :3], [0.0, 1.0, 0.5], atol=1e-6)
    assert out[0, 6] == pytest.approx(0.1 + np.pi / 2)
    assert yaw_of(pose_matrix(0, 0, 0, 0.7)) == pytest.approx(0.7)


def test_points_in_boxes():
    boxes = np.array([[0, 0, 1, 4, 2, 2, np.pi / 4], [10, 0, 1, 1, 1, 1, 0]], np.float64)
    pts = np.array([[0, 0, 1], [1.2, 1.2, 1], [1.2, -1.2, 1], [10, 0, 0.6], [10, 0, 2.0]])
    got = points_in_boxes(pts, boxes)
    np.testing.assert_array_equal(got[:, 0], [True, True, False, False, False])
    np.testing.assert_array_equal(got[:, 1], [False, False, False, True, False])


def _box(x, y, length, w, yaw=0.0):
    return [x, y, 0.0, length, w, 1.0, yaw]


def test_bev_iou_known_cases():
    a = np.array([_box(0, 0, 2, 2)])
    b = np.array(
        [_box(0, 0, 2, 2), _box(1, 0, 2, 2), _box(5, 5, 2, 2), _box(0, 0, 2, 2, np.pi / 4)]
    )
    iou = bev_iou(a, b)[0]
    assert iou[0] == pytest.approx(1.0)
    assert iou[1] == pytest.approx(1.0 / 3.0)
    assert iou[2] == 0.0
    inter = 8.0 * (np.sqrt(2.0) - 1.0)  # square vs the same square turned 45 degrees
    assert iou[3] == pytest.approx(inter / (8.0 - inter))


def test_bev_iou_matches_monte_carlo():
    rng = np.random.default_rng(1)
    a = np.column_stack(
        [
            rng.uniform(-2, 2, (30, 2)),
            np.zeros(30),
            rng.uniform(1, 5, (30, 2)),
            np.ones(30),
            rng.uniform(-np.pi, np.pi, 30),
        ]
    )
    b = np.column_stack(
        [
            rng.uniform(-2, 2, (30, 2)),
            np.zeros(30),
            rng.uniform(1, 5, (30, 2)),
            np.ones(30),
            rng.uniform(-np.pi, np.pi, 30),
        ]
    )
    iou = bev_iou(a, b)
    samples = np.column_stack([rng.uniform(-6, 6, (200_000, 2)), np.zeros(200_000)])
    ina = points_in_boxes(samples, a)
    inb = points_in_boxes(samples, b)
    for i in range(0, 30, 3):
        j = i
        inter = np.sum(ina[:, i] & inb[:, j])
        union = np.sum(ina[:, i] | inb[:, j])
        assert iou[i, j] == pytest.approx(inter / union, abs=0.02)


def test_bev_iou_empty():
    assert bev_iou(np.zeros((0, 7)), np.zeros((3, 7))).shape == (0, 3)


def test_bev_iou_matches_shapely_on_random_rotated_boxes():
    from shapely.geometry import Polygon

    from conductor.core.geometry import bev_corners, bev_iou

    rng = np.random.default_rng(11)
    n = 60
    boxes = np.column_stack(
        [
            rng.uniform(-4, 4, (n, 2)),
            np.zeros(n),
            rng.uniform(0.5, 6.0, (n, 2)),
            np.ones(n),
            rng.uniform(-np.pi, np.pi, n),
        ]
    ).astype(np.float32)
    ours = bev_iou(boxes, boxes)
    polys = [Polygon(c) for c in bev_corners(boxes.astype(np.float64))]
    oracle = np.array([[a.intersection(b).area / a.union(b).area for b in polys] for a in polys])
    assert (oracle > 0.05).sum() > n  # the random boxes overlap often enough to test
    np.testing.assert_allclose(ours, oracle, atol=1e-6)


def test_the_upper_iou_is_the_full_matrix_above_its_diagonal_value_for_value():
    from conductor.core.geometry import bev_iou_upper

    rng = np.random.default_rng(11)
    n = 60  # a cluster, so many pairs overlap, plus a few far boxes
    boxes = np.zeros((n, 7))
    boxes[:, :2] = rng.normal(0.0, 2.0, (n, 2))
    boxes[-5:, :2] += 50.0
    boxes[:, 3:6] = rng.uniform([3.5, 1.6, 1.4], [5.0, 2.1, 1.8], (n, 3))
    boxes[:, 6] = rng.uniform(-np.pi, np.pi, n)
    upper = bev_iou_upper(boxes, chunk=37)  # pairs spread over several chunks
    full = bev_iou(boxes, boxes)
    assert np.array_equal(upper, np.triu(full, 1))
    assert (upper > 0).sum() > n  # it is not the empty matrix
    assert bev_iou_upper(np.zeros((0, 7))).shape == (0, 0)
