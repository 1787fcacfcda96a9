"""Geometry in the project's conventions: SE(3) poses, boxes, BEV polygons, IoU.

Boxes are ``(x, y, z, l, w, h, yaw)`` with z at the centre; poses are 4x4 matrices
mapping agent coordinates to locale coordinates. Every function is vectorized.
"""

from __future__ import annotations

import numpy as np

from conductor.core.contracts import BOX_DIM, check_array


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Map angles (radians) to [-π, π)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def rot_z(yaw: float) -> np.ndarray:
    """3x3 rotation about +z by ``yaw`` radians (counter-clockwise)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose_matrix(
    x: float, y: float, z: float, yaw: float, pitch: float = 0.0, roll: float = 0.0
) -> np.ndarray:
    """SE(3) from translation and intrinsic z-y-x (yaw, pitch, roll) angles, radians."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    rot = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = (x, y, z)
    return pose


def pose_to_xyz_ypr(pose: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """Inverse of :func:`pose_matrix`: ``(x, y, z, yaw, pitch, roll)``."""
    rot = pose[:3, :3]
    pitch = float(np.arcsin(np.clip(-rot[2, 0], -1.0, 1.0)))
    yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))
    roll = float(np.arctan2(rot[2, 1], rot[2, 2]))
    x, y, z = (float(v) for v in pose[:3, 3])
    return x, y, z, yaw, pitch, roll


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (exact, no general matrix inverse)."""
    inv = np.eye(4)
    rot_t = pose[:3, :3].T
    inv[:3, :3] = rot_t
    inv[:3, 3] = -rot_t @ pose[:3, 3]
    return inv


def relative_pose(from_pose: np.ndarray, to_pose: np.ndarray) -> np.ndarray:
    """Transform taking coordinates in ``from``'s frame to ``to``'s frame."""
    return invert_pose(to_pose) @ from_pose


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points; keeps the input's float dtype."""
    out = points @ pose[:3, :3].T.astype(points.dtype) + pose[:3, 3].astype(points.dtype)
    return np.asarray(out, dtype=points.dtype)


def yaw_of(pose: np.ndarray) -> float:
    """Heading of a pose's x axis projected on the ground plane."""
    return float(np.arctan2(pose[1, 0], pose[0, 0]))


def transform_boxes(pose: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Move (N, 7) boxes by a transform whose rotation is about z only (yaw added)."""
    check_array(boxes, "boxes", (None, BOX_DIM))
    out = boxes.copy()
    out[:, :3] = transform_points(pose, boxes[:, :3].astype(np.float64)).astype(boxes.dtype)
    out[:, 6] = wrap_angle(boxes[:, 6] + yaw_of(pose))
    return out


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """(N, 4, 2) BEV corners in counter-clockwise order.

    Order in the box frame: front-right (+l/2, -w/2), front-left (+l/2, +w/2),
    rear-left (-l/2, +w/2), rear-right (-l/2, -w/2).
    """
    check_array(boxes, "boxes", (None, BOX_DIM))
    half_l = boxes[:, 3:4] / 2.0
    half_w = boxes[:, 4:5] / 2.0
    local_x = np.concatenate([half_l, half_l, -half_l, -half_l], axis=1)
    local_y = np.concatenate([-half_w, half_w, half_w, -half_w], axis=1)
    c, s = np.cos(boxes[:, 6:7]), np.sin(boxes[:, 6:7])
    x = boxes[:, 0:1] + c * local_x - s * local_y
    y = boxes[:, 1:2] + s * local_x + c * local_y
    return np.stack([x, y], axis=-1)


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(N, 8, 3) corners: the four BEV corners at the bottom, then the same at the top."""
    bev = bev_corners(boxes)
    z_lo = (boxes[:, 2] - boxes[:, 5] / 2.0)[:, None, None]
    z_hi = (boxes[:, 2] + boxes[:, 5] / 2.0)[:, None, None]
    bottom = np.concatenate([bev, np.broadcast_to(z_lo, bev.shape[:2] + (1,))], axis=-1)
    top = np.concatenate([bev, np.broadcast_to(z_hi, bev.shape[:2] + (1,))], axis=-1)
    return np.concatenate([bottom, top], axis=1)


def points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(P, N) bool: whether point p lies inside box n (boundaries included)."""
    check_array(points, "points", (None, 3))
    check_array(boxes, "boxes", (None, BOX_DIM))
    d = points[:, None, :] - boxes[None, :, :3]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    local_x = d[..., 0] * c + d[..., 1] * s
    local_y = -d[..., 0] * s + d[..., 1] * c
    eps = 1e-6
    return (
        (np.abs(local_x) <= boxes[:, 3] / 2.0 + eps)
        & (np.abs(local_y) <= boxes[:, 4] / 2.0 + eps)
        & (np.abs(d[..., 2]) <= boxes[:, 5] / 2.0 + eps)
    )


def polygon_area(polygon: np.ndarray) -> np.ndarray:
    """Shoelace area of (..., V, 2) simple polygons (absolute value)."""
    x, y = polygon[..., 0], polygon[..., 1]
    return 0.5 * np.abs(np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, -1))


def _inside_convex(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """points (..., P, 2) inside counter-clockwise convex polygon (..., V, 2)."""
    a = polygon
    b = np.roll(polygon, -1, axis=-2)
    edge = (b - a)[..., None, :, :]
    rel = points[..., :, None, :] - a[..., None, :, :]
    cross = edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0]
    return np.all(cross >= -1e-9, axis=-1)


def convex_intersection_area(poly_a: np.ndarray, poly_b: np.ndarray) -> np.ndarray:
    """Intersection area of pairs of counter-clockwise convex quads, (..., 4, 2) each.

    Vectorized: candidate vertices are A's corners inside B, B's corners inside A
    and all edge-edge crossings; the valid ones are sorted by angle about their mean
    and the area follows from the shoelace formula.
    """
    a0 = poly_a
    a1 = np.roll(poly_a, -1, axis=-2)
    b0 = poly_b
    b1 = np.roll(poly_b, -1, axis=-2)
    # Edge-edge crossings: A edge i against B edge j -> (..., 4, 4).
    da = (a1 - a0)[..., :, None, :]
    db = (b1 - b0)[..., None, :, :]
    diff = b0[..., None, :, :] - a0[..., :, None, :]
    denom = da[..., 0] * db[..., 1] - da[..., 1] * db[..., 0]
    safe = np.where(np.abs(denom) < 1e-12, 1.0, denom)
    t = (diff[..., 0] * db[..., 1] - diff[..., 1] * db[..., 0]) / safe
    u = (diff[..., 0] * da[..., 1] - diff[..., 1] * da[..., 0]) / safe
    cross_ok = (np.abs(denom) >= 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    cross_pts = a0[..., :, None, :] + t[..., None] * da
    lead = poly_a.shape[:-2]
    cand = np.concatenate(
        [poly_a, poly_b, cross_pts.reshape(lead + (16, 2))], axis=-2
    )  # (..., 24, 2)
    valid = np.concatenate(
        [
            _inside_convex(poly_a, poly_b),
            _inside_convex(poly_b, poly_a),
            cross_ok.reshape(lead + (16,)),
        ],
        axis=-1,
    )
    count = valid.sum(axis=-1)
    weights = valid[..., None].astype(poly_a.dtype)
    centre = (cand * weights).sum(axis=-2) / np.maximum(count, 1)[..., None]
    rel = cand - centre[..., None, :]
    angle = np.where(valid, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(angle, axis=-1)
    pts = np.take_along_axis(cand, order[..., None], axis=-2)
    idx = np.arange(cand.shape[-2])
    nxt = np.where(idx + 1 < count[..., None], idx + 1, 0)
    pts_next = np.take_along_axis(pts, nxt[..., None], axis=-2)
    in_poly = idx < count[..., None]
    cross = pts[..., 0] * pts_next[..., 1] - pts_next[..., 0] * pts[..., 1]
    area = 0.5 * np.abs(np.sum(np.where(in_poly, cross, 0.0), axis=-1))
    return np.where(count >= 3, area, 0.0)


def bev_iou(boxes_a: np.ndarray, boxes_b: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """(N, M) rotated bird's-eye-view IoU between two box sets."""
    return _bev_iou(boxes_a, boxes_b, chunk, upper=False)


def bev_iou_upper(boxes: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """(N, N) rotated BEV IoU of each box with every later one (i < j), 0 on and below the
    diagonal: ``np.triu(bev_iou(boxes, boxes), 1)`` at half the pairs (what NMS reads)."""
    return _bev_iou(boxes, boxes, chunk, upper=True)


def _bev_iou(boxes_a: np.ndarray, boxes_b: np.ndarray, chunk: int, upper: bool) -> np.ndarray:
    check_array(boxes_a, "boxes_a", (None, BOX_DIM))
    check_array(boxes_b, "boxes_b", (None, BOX_DIM))
    n, m = boxes_a.shape[0], boxes_b.shape[0]
    out = np.zeros((n, m), dtype=np.float64)
    if n == 0 or m == 0:
        return out
    ca = bev_corners(boxes_a.astype(np.float64))
    cb = bev_corners(boxes_b.astype(np.float64))
    area_a = boxes_a[:, 3].astype(np.float64) * boxes_a[:, 4]
    area_b = boxes_b[:, 3].astype(np.float64) * boxes_b[:, 4]
    # Pairs whose circumscribed circles do not meet cannot overlap: skip them.
    radius_a = 0.5 * np.hypot(boxes_a[:, 3], boxes_a[:, 4])
    radius_b = 0.5 * np.hypot(boxes_b[:, 3], boxes_b[:, 4])
    centre_d = np.hypot(
        boxes_a[:, None, 0] - boxes_b[None, :, 0], boxes_a[:, None, 1] - boxes_b[None, :, 1]
    )
    near = centre_d < radius_a[:, None] + radius_b[None, :]
    if upper:
        near &= np.arange(n)[:, None] < np.arange(m)[None, :]
    ii, jj = np.nonzero(near)
    for start in range(0, ii.size, chunk):
        i = ii[start : start + chunk]
        j = jj[start : start + chunk]
        inter = convex_intersection_area(ca[i], cb[j])
        union = area_a[i] + area_b[j] - inter
        out[i, j] = np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)
    return out
