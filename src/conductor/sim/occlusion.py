"""Line-of-sight occlusion: is an object hidden from a sensor by other boxes?

This is the sensor-independent definition of "RSU-occluded" (the paper's 3D
line-of-sight test): nine sight lines run from the sensor to points spread over
the object (its centre, four points near the footprint corners at mid-height and
four near the roof); the object is occluded when at least a given share of them
is blocked by any other box (vehicles, parked vehicles or buildings).
"""

from __future__ import annotations

import numpy as np

from conductor.core.geometry import bev_corners

SAMPLES_PER_OBJECT = 9


def sample_points(boxes: np.ndarray) -> np.ndarray:
    """(M, 9, 3) sight-line targets on each box."""
    b = boxes.astype(np.float64)
    shrunk = b.copy()
    shrunk[:, 3:5] *= 0.7
    corners = bev_corners(shrunk)  # (M, 4, 2)
    mid = np.broadcast_to(b[:, None, 2:3], (len(b), 4, 1))
    top = mid + 0.35 * b[:, None, 5:6]
    centre = b[:, None, :3]
    return np.concatenate(
        [centre, np.concatenate([corners, mid], -1), np.concatenate([corners, top], -1)], axis=1
    )


def segments_blocked(
    origin: np.ndarray,
    targets: np.ndarray,
    boxes: np.ndarray,
    ignore: np.ndarray,
    owners: np.ndarray | None = None,
) -> np.ndarray:
    """(S,) bool: segment origin→targets[s] passes through a box other than ``ignore[s]``.

    targets: (S, 3); boxes: (B, 7); ignore: (S,) index into ``boxes`` (-1 for none), or,
    with ``owners`` (B,), the owner whose boxes segment s ignores (a vehicle made of
    several boxes). A box containing the origin does not block (the sensor's own mount).
    """
    s_count, b_count = targets.shape[0], boxes.shape[0]
    if s_count == 0 or b_count == 0:
        return np.zeros(s_count, dtype=bool)
    b = boxes.astype(np.float64)
    d = targets.astype(np.float64) - origin[None, :]  # (S, 3), segment = origin + t d, t in [0,1]
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    o = origin[None, :] - b[:, :3]  # (B, 3)
    ox = c * o[:, 0] + s * o[:, 1]
    oy = -s * o[:, 0] + c * o[:, 1]
    oz = o[:, 2]
    dx = c[None, :] * d[:, None, 0] + s[None, :] * d[:, None, 1]  # (S, B)
    dy = -s[None, :] * d[:, None, 0] + c[None, :] * d[:, None, 1]
    dz = np.broadcast_to(d[:, None, 2], dx.shape)
    t_near = np.zeros(dx.shape)
    t_far = np.full(dx.shape, 1.0 - 1e-6)
    miss = np.zeros(dx.shape, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for dirs, org, h in ((dx, ox, b[:, 3] / 2), (dy, oy, b[:, 4] / 2), (dz, oz, b[:, 5] / 2)):
            parallel = np.abs(dirs) < 1e-12
            t1 = (-h[None, :] - org[None, :]) / dirs
            t2 = (h[None, :] - org[None, :]) / dirs
            lo = np.where(parallel, -np.inf, np.minimum(t1, t2))
            hi = np.where(parallel, np.inf, np.maximum(t1, t2))
            miss |= parallel & (np.abs(org[None, :]) > h[None, :])
            t_near = np.maximum(t_near, lo)
            t_far = np.minimum(t_far, hi)
    origin_inside = (
        (np.abs(ox) <= b[:, 3] / 2) & (np.abs(oy) <= b[:, 4] / 2) & (np.abs(oz) <= b[:, 5] / 2)
    )
    blocked = ~miss & (t_near <= t_far) & ~origin_inside[None, :]
    if owners is None:
        rows = np.nonzero(ignore >= 0)[0]
        blocked[rows, ignore[rows]] = False
    else:
        blocked &= owners[None, :] != ignore[:, None]
    return np.asarray(blocked.any(axis=1))


def line_of_sight_occluded(
    origin: np.ndarray,
    objects: np.ndarray,
    blockers: np.ndarray,
    object_in_blockers: np.ndarray,
    blocked_share: float = 0.5,
    owners: np.ndarray | None = None,
) -> np.ndarray:
    """(M,) bool: share of blocked sight lines to each object ≥ ``blocked_share``.

    objects: (M, 7); blockers: (B, 7); object_in_blockers: (M,) index of each object
    in ``blockers`` (so it does not occlude itself), -1 if absent; with ``owners``
    (B,), each object's id among the blockers' owners instead.
    """
    m = objects.shape[0]
    if m == 0:
        return np.zeros(0, dtype=bool)
    targets = sample_points(objects).reshape(-1, 3)
    ignore = np.repeat(object_in_blockers, SAMPLES_PER_OBJECT)
    blocked = segments_blocked(origin, targets, blockers, ignore, owners)
    blocked = blocked.reshape(m, SAMPLES_PER_OBJECT)
    return np.asarray(blocked.mean(axis=1) >= blocked_share - 1e-9)
