"""Vectorized association: gated centre distance, BEV GIoU, Hungarian assignment.

Stock AB3DMOT computes a 3D GIoU per (track, detection) pair in Python; here the
BEV GIoU of every gated pair is one array computation: the intersection from the
vectorized convex clipping of ``conductor.core.geometry`` and the enclosing convex
hull of the two boxes' eight corners by a vectorized gift-wrapping walk.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from conductor.core.errors import ConductorError
from conductor.core.geometry import bev_corners, convex_intersection_area
from conductor.tracking.config import TrackerConfig

_BIG = 1e6


def convex_hull_area(points: np.ndarray) -> np.ndarray:
    """Area of the convex hull of (P, V, 2) point sets, vectorized over P."""
    p, v, _ = points.shape
    rows = np.arange(p)
    # Start at the lowest-x (then lowest-y) point, walk counter-clockwise.
    key = points[..., 0] * 1e6 + points[..., 1]
    start = np.argmin(key, axis=1)
    current = start.copy()
    area2 = np.zeros(p)
    done = np.zeros(p, dtype=bool)
    for _ in range(v):
        cur_pt = points[rows, current]  # (P, 2)
        rel = points - cur_pt[:, None, :]  # (P, V, 2)
        # cross[p, q, r] > 0 when r lies left of cur -> q.
        cross = rel[:, :, None, 0] * rel[:, None, :, 1] - rel[:, :, None, 1] * rel[:, None, :, 0]
        dist2 = np.sum(rel**2, axis=-1)
        is_self = dist2 < 1e-18
        # q is a hull successor when no point lies to its right (clockwise side).
        ok = np.all((cross >= -1e-9) | is_self[:, None, :], axis=2) & ~is_self
        # Among collinear successors take the farthest.
        score = np.where(ok, dist2, -1.0)
        nxt = np.argmax(score, axis=1)
        has = score[rows, nxt] >= 0
        nxt_pt = points[rows, nxt]
        step = cur_pt[:, 0] * nxt_pt[:, 1] - nxt_pt[:, 0] * cur_pt[:, 1]
        active = ~done & has
        area2 = area2 + np.where(active, step, 0.0)
        current = np.where(active, nxt, current)
        done |= ~has | (current == start)
        if done.all():
            break
    return 0.5 * np.abs(area2)


def giou_pairs(
    boxes_a: np.ndarray, boxes_b: np.ndarray, ia: np.ndarray, ib: np.ndarray
) -> np.ndarray:
    """BEV GIoU of the pairs (boxes_a[ia], boxes_b[ib])."""
    if ia.size == 0:
        return np.zeros(0)
    ca = bev_corners(boxes_a[ia].astype(np.float64))
    cb = bev_corners(boxes_b[ib].astype(np.float64))
    inter = convex_intersection_area(ca, cb)
    area_a = boxes_a[ia, 3].astype(np.float64) * boxes_a[ia, 4]
    area_b = boxes_b[ib, 3].astype(np.float64) * boxes_b[ib, 4]
    union = area_a + area_b - inter
    hull = convex_hull_area(np.concatenate([ca, cb], axis=1))
    return inter / np.maximum(union, 1e-12) - (hull - union) / np.maximum(hull, 1e-12)


def gate_radii(config: TrackerConfig, hits: np.ndarray, since_observed: np.ndarray) -> np.ndarray:
    """(M,) centre-distance gate of each track, metres.

    ``"fixed"``: ``gate_distance`` for every track. ``"time"``: ``gate_floor`` plus the
    distance the prediction can be off by in the ``since_observed`` seconds since the
    track was last matched, at ``gate_speed`` for a track with a measured velocity and
    ``birth_gate_speed`` for one matched only once (predicted at rest), capped at
    ``gate_distance``. A 4 m gate at 10 Hz admits a 40 m/s jump, which a newborn reads
    as its velocity.
    """
    hits = np.asarray(hits)
    if config.gate_scaling == "fixed":
        return np.full(len(hits), config.gate_distance)
    speed = np.where(hits <= 1, config.birth_gate_speed, config.gate_speed)
    grown = config.gate_floor + speed * np.maximum(np.asarray(since_observed, np.float64), 0.0)
    return np.minimum(config.gate_distance, grown)


def lateral_gate_radii(
    config: TrackerConfig,
    hits: np.ndarray,
    since_observed: np.ndarray,
    velocities: np.ndarray,
    radii: np.ndarray,
) -> np.ndarray | None:
    """(M,) cross-track radius of each track's gate, or None where every gate is a circle.

    With ``lateral_gate_speed`` set (and the time gate), a track matched more than once
    and moving at ``heading_from_velocity_speed`` or more gets ``gate_floor`` plus
    ``lateral_gate_speed`` times the ``since_observed`` seconds across its velocity,
    at most its radius along it (``radii``, from :func:`gate_radii`); the rest keep
    their radius both ways.
    """
    if config.lateral_gate_speed is None or config.gate_scaling != "time":
        return None
    radii = np.asarray(radii, np.float64)
    speed = np.hypot(velocities[:, 0], velocities[:, 1]) if len(velocities) else np.zeros(0)
    moving = (np.asarray(hits) > 1) & (speed >= config.heading_from_velocity_speed)
    since = np.maximum(np.asarray(since_observed, np.float64), 0.0)
    across = config.gate_floor + config.lateral_gate_speed * since
    return np.where(moving, np.minimum(radii, across), radii)


def within_gate(
    offsets: np.ndarray,
    radii: np.ndarray,
    lateral: np.ndarray | None = None,
    velocities: np.ndarray | None = None,
) -> np.ndarray:
    """(M, N) whether detection n's centre lies in track m's gate.

    ``offsets`` (M, N, 2) detection centre minus predicted track centre; ``radii`` (M,).
    ``lateral`` None: a circle of ``radii``. Else an ellipse, ``radii`` along each
    track's ``velocities`` (M, 2) direction and ``lateral`` across it (a track at rest
    points along x; its two radii are then equal, see :func:`lateral_gate_radii`).
    """
    radii = np.asarray(radii, np.float64)
    if lateral is None:
        return np.hypot(offsets[..., 0], offsets[..., 1]) <= radii[:, None]
    if velocities is None:
        raise ConductorError("an elliptical gate needs the tracks' velocities")
    speed = np.hypot(velocities[:, 0], velocities[:, 1])
    safe = np.where(speed > 0, speed, 1.0)
    ux = np.where(speed > 0, velocities[:, 0] / safe, 1.0)[:, None]
    uy = np.where(speed > 0, velocities[:, 1] / safe, 0.0)[:, None]
    along = offsets[..., 0] * ux + offsets[..., 1] * uy
    across = offsets[..., 1] * ux - offsets[..., 0] * uy
    ra = np.maximum(radii, 1e-9)[:, None]
    rc = np.maximum(np.asarray(lateral, np.float64), 1e-9)[:, None]
    return (along / ra) ** 2 + (across / rc) ** 2 <= 1.0


def cost_matrix(
    track_boxes: np.ndarray,
    det_boxes: np.ndarray,
    gate_distance: float | np.ndarray,
    lateral: np.ndarray | None = None,
    velocities: np.ndarray | None = None,
) -> np.ndarray:
    """(M, N) cost 1 − GIoU for pairs within the centre-distance gate, else a huge cost.

    ``gate_distance`` is one radius for every track or an (M,) radius per track;
    ``lateral`` and ``velocities`` (M, 2) make each gate an ellipse (:func:`within_gate`).
    """
    m, n = len(track_boxes), len(det_boxes)
    cost = np.full((m, n), _BIG)
    if m == 0 or n == 0:
        return cost
    offsets = det_boxes[None, :, :2] - track_boxes[:, None, :2]
    gate = np.broadcast_to(np.asarray(gate_distance, np.float64), (m,))
    ia, ib = np.nonzero(within_gate(offsets, gate, lateral, velocities))
    cost[ia, ib] = 1.0 - giou_pairs(track_boxes, det_boxes, ia, ib)
    return cost


def assign(cost: np.ndarray, giou_threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hungarian matches with GIoU ≥ threshold: (matches (K, 2), unmatched tracks, dets)."""
    m, n = cost.shape
    if m == 0 or n == 0:
        return np.zeros((0, 2), np.int64), np.arange(m), np.arange(n)
    rows, cols = linear_sum_assignment(cost)
    ok = cost[rows, cols] <= 1.0 - giou_threshold
    matches = np.column_stack([rows[ok], cols[ok]]).astype(np.int64)
    unmatched_t = np.setdiff1d(np.arange(m), matches[:, 0])
    unmatched_d = np.setdiff1d(np.arange(n), matches[:, 1])
    return matches, unmatched_t, unmatched_d
