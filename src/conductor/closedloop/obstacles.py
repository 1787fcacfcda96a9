"""What the ego's planner checks: the world model's forecasts and its own detections.

As the authors' vehicle side merges them (``shared/notes/authors_code.md``): the union
of the edge's tracks and the ego's local detections, the edge winning within 4 m.
Each edge track becomes an :class:`Obstacle` whose modes are its forecast's
trajectories, most probable first, prefixed with the track's position at the
forecast's origin (a track the forecast does not cover rolls forward at its
velocity); a local detection is an obstacle held where it was seen (the ego runs no
tracker of its own).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from conductor.closedloop.planner import Obstacle
from conductor.core.contracts import Detections, WorldModel
from conductor.core.geometry import bev_iou

MERGE_RADIUS_M = 4.0
ROLL_OUT_S = 4.0  # how far a track without a forecast is rolled forward


SELF_RADIUS_M = 2.5  # a track this close to the ego's own position is the ego


def is_self(boxes: np.ndarray, pose: np.ndarray, size: tuple[float, float]) -> np.ndarray:
    """(N,) which of (N, 7) ``boxes`` are the ego at ``pose`` (x, y, yaw) with footprint
    ``size`` (length, width): centres within ``SELF_RADIUS_M`` of its own, or footprints
    that overlap its own. Two vehicles do not overlap, and a box of the ego lags it or
    is cut short where only part of it is seen: on the blind overtake's dev seed 1 the
    ego's own track trailed it by 2.5–3.5 m as it pulled back in, and its forecast,
    faster than the ego, braked it to a stop (Joint, late fusion)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    near = np.hypot(*(boxes[:, :2] - pose[:2]).T) < SELF_RADIUS_M
    ego = np.array([[pose[0], pose[1], 0.0, size[0], size[1], 1.5, pose[2]]])
    flat = boxes.copy()
    flat[:, 2], flat[:, 5] = 0.0, 1.5  # footprints only
    return near | (bev_iou(ego, flat)[0] > 0.0)


def from_world_model(
    wm: WorldModel,
    exclude: set[int] | None = None,
    self_pose: np.ndarray | None = None,
    self_size: tuple[float, float] = (4.6, 1.9),
    min_score: float | None = None,
) -> list[Obstacle]:
    """One obstacle per track of ``wm``, leaving out ``exclude`` (track ids), the
    tracks that are the ego (:func:`is_self`) at ``self_pose`` (x, y, yaw: where it was
    at the world model's represent time; an edge's tracker does not know which track
    is the ego) and, with ``min_score``, the tracks whose confidence
    (``Tracks.scores``) is below it (tracks without one stay)."""
    fc, tracks = wm.forecast, wm.tracks
    doubtful = np.zeros(len(tracks.ids), bool)
    if min_score is not None and len(tracks.scores) == len(tracks.ids):
        doubtful = tracks.scores < min_score
    row_of = {int(t): i for i, t in enumerate(fc.track_ids)}
    itself = (
        np.zeros(len(tracks.ids), bool)
        if self_pose is None
        else is_self(tracks.boxes, self_pose, self_size)
    )
    out = []
    for i, tid in enumerate(tracks.ids.tolist()):
        if exclude and tid in exclude:
            continue
        if itself[i] or doubtful[i]:
            continue
        xy = tracks.boxes[i, :2].astype(np.float64)
        size = (float(tracks.boxes[i, 3]), float(tracks.boxes[i, 4]))
        yaw = float(tracks.boxes[i, 6])
        vel = tracks.velocities[i, :2].astype(np.float64)
        row = row_of.get(tid)
        if row is not None and fc.trajectories.shape[2] > 0:
            order = np.argsort(-fc.probabilities[row], kind="stable")
            trajs = fc.trajectories[row, order].astype(np.float64)
            modes = np.concatenate([np.broadcast_to(xy, (len(trajs), 1, 2)), trajs], axis=1)
        else:
            steps = np.arange(int(ROLL_OUT_S / fc.dt) + 1)[:, None] * fc.dt
            modes = (xy + steps * vel)[None]
        out.append(Obstacle(tid, fc.t_origin, fc.dt, modes, True, size, yaw, vel))
    return out


def read_as_present(obstacles: list[Obstacle], t_now: float) -> list[Obstacle]:
    """The world model's obstacles with each forecast's first point read as the present
    (``t0 = t_now``): a planner that does not re-index forecasts by their age, so a
    world model ``a`` seconds old shows every vehicle where it was ``a`` seconds ago
    (``PlannerConfig.reindex_by_age = False``). The ego's own detections keep their
    sensing time."""
    return [replace(ob, t0=t_now) if ob.edge else ob for ob in obstacles]


def from_detections(det: Detections, first_id: int = -1) -> list[Obstacle]:
    """The ego's own detections, each held where it was seen; ids count down from
    ``first_id`` (negative, so they never collide with the edge's track ids)."""
    return [
        Obstacle(
            first_id - k,
            det.t_sense,
            1.0,
            det.boxes[k, :2].astype(np.float64)[None, None],
            edge=False,
            size=(float(det.boxes[k, 3]), float(det.boxes[k, 4])),
            yaw=float(det.boxes[k, 6]),
        )
        for k in range(len(det.boxes))
    ]


def merge(
    edge: list[Obstacle], local: list[Obstacle], t_now: float, radius: float = MERGE_RADIUS_M
) -> list[Obstacle]:
    """``edge`` plus the local obstacles farther than ``radius`` from every edge one now."""
    if not edge or not local:
        return [*edge, *local]
    now = np.array([t_now])
    edge_xy = np.array([ob.positions(now, 1)[0, 0] for ob in edge])
    kept = [
        ob for ob in local if np.hypot(*(edge_xy - ob.positions(now, 1)[0, 0]).T).min() > radius
    ]
    return [*edge, *kept]


MEMORY_S = 1.0  # how long the planner keeps an obstacle whose track has vanished


class ObstacleMemory:
    """The planner's short memory of tracks that vanished from the world model.

    A fast vehicle passing behind a stopped queue flickers in and out of the agents'
    views; the edge's tracker then easily swaps its track for a new one whose
    velocity starts from zero and needs several updates to converge (dev seed 0 of
    the occluded LTAP/OD cell, Static: the threat's track was replaced 0.6 s before
    the crossing by one at 5 m/s, whose forecast no longer reached the ego's path
    until TTC 0.8 s). Absence of a track is not evidence of absence, and a new track
    is not yet evidence of a new velocity, so an edge obstacle whose track is gone is
    kept on its last forecast for ``memory_s`` beside whatever replaced it (the check
    is conservative: two forecasts of one vehicle can only add conflicts)."""

    def __init__(self, memory_s: float = MEMORY_S) -> None:
        self.memory_s = memory_s
        self._last: dict[int, tuple[float, Obstacle]] = {}  # track id -> (last seen, obstacle)

    def recall(self, current: list[Obstacle], t_now: float) -> list[Obstacle]:
        """``current`` plus the remembered obstacles not in it."""
        for ob in current:
            if ob.edge:
                self._last[ob.track_id] = (t_now, ob)
        here = {ob.track_id for ob in current}
        kept = []
        for tid, (seen, ob) in list(self._last.items()):
            if t_now - seen > self.memory_s:
                del self._last[tid]
            elif tid not in here:
                kept.append(ob)
        return [*current, *kept]
