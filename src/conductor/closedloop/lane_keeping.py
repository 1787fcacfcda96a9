"""What the ego expects of vehicles on a lane: that they keep to it.

A learned forecast errs sideways: on the blind overtake (dev seed 0, Joint) one fresh
MTR-lite forecast of the oncoming car put it 1.25 m towards the ego's lane 2 s ahead
while the track itself was within 0.5 m and 2° of the car, and the planner's footprint
check (three discs each, 0.3 m margin) latched an emergency stop behind the truck for
a car passing in its own lane. A map-based planner reads a forecast of a vehicle that
is on a lane as a movement *along* the lane graph (the lane-sequence and
centre-line-following predictors of production stacks and of the field's baselines:
Apollo's lane-sequence evaluator, Argoverse's nearest-centre-line baseline): where the
vehicle goes along its lane is the forecast's, how far from the lane's centre is the
vehicle's own.

Whether a vehicle is on a lane is read from its present, not from its forecast (as
production stacks split on-lane from off-lane agents by their current state): an edge
obstacle is on a lane when its origin lies within half a lane of a centre line whose
direction agrees with the box's heading (``ALIGNED_COS``, as the signal expectation
uses). Its forecast then moves along the lanes *ahead of it* (its lane, and from an approach
lane every connector and exit leaving it). Every sample takes the nearest point of
those centre lines within a lane's width whose direction agrees with the sample's own
direction of travel, or the nearest point where none does (a mode that cuts across
where no lane turns keeps its progress along the lane). It keeps its position along
that line and takes the lateral offset the vehicle has at the origin. A still sample
takes the direction of the last moving one, so a queued car's forecast that wanders a
few centimetres each step stays on its lane instead of swinging its footprint.
Obstacles off the lane graph (parked cars, a vehicle heading across lanes or between
them) and the ego's own detections are left as they are, so a vehicle that has begun
to swerve is checked on its forecast. What is given up: a swerve, lane change or
cut-in that the forecast foresees before the vehicle's box shows it.

Examples on the blind overtake's dev seeds: seed 1 (clear, Static), the oncoming car's
track 7° off its lane, and its forecast leaving the road, let the ego pull out in
front of it; seed 1 (clear, Joint), the van beside the truck had a second mode
cutting across into the ego's lane, which braked the ego as it returned.

Lane changes are not followed: a forecast drifting towards the next lane of its
direction is kept to its own (dev seed 1 of the occluded overtake: snapped to the
nearer lane, the oncoming car's forecast jumped to the outer lane and the ego pulled
out in front of it); the traffic model makes no lane changes.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from conductor.closedloop.planner import Obstacle
from conductor.closedloop.right_of_way import ALIGNED_COS, LANE_HALF_WIDTH_M
from conductor.core.errors import ConfigError
from conductor.sim.locale_map import LocaleMap

STEP_M = 0.5  # resolution of the centre lines
STILL_M = 0.02  # a sample that moves less than this per forecast step has no direction
CANDIDATES = 16  # nearest centre-line points tried (a lane gives ≈ 7–14 within reach)


class LaneKeeping:
    """Holds the forecasts of vehicles on a lane to their offset from its centre line."""

    def __init__(
        self,
        locale: LocaleMap,
        half_width: float = LANE_HALF_WIDTH_M,
        aligned_cos: float = ALIGNED_COS,
    ) -> None:
        if not half_width > 0 or not -1.0 < aligned_cos < 1.0:
            raise ConfigError("lane keeping: half_width > 0 and aligned_cos in (-1, 1)")
        self.half_width = float(half_width)
        self.aligned_cos = float(aligned_cos)
        points, directions, ids = [], [], []
        for lane in locale.lanes:
            p, d = _sampled(lane.polyline)
            points.append(p)
            directions.append(d)
            ids.append(np.full(len(p), lane.id))
        self._points = np.concatenate(points)
        self._directions = np.concatenate(directions)
        self._lane = np.concatenate(ids)
        self._tree = cKDTree(self._points)
        lanes_ahead = _lanes_ahead(locale)
        self._ahead = {k: np.flatnonzero(np.isin(self._lane, v)) for k, v in lanes_ahead.items()}
        self._trees: dict[int, cKDTree] = {}  # per lane, over the points ahead of it
        self._cache: dict[tuple[int, float], tuple[np.ndarray, np.ndarray]] = {}

    def apply(self, obstacles: list[Obstacle], modes: int | None = None) -> list[Obstacle]:
        """``obstacles`` with the forecasts of edge vehicles on a lane kept to it: their
        first ``modes`` modes (None: all; the planner checks its top ``modes``). A world
        model is read on several ticks, so each obstacle's result is kept until its
        forecast's origin time passes."""
        out, cache = [], {}
        for ob in obstacles:
            if not ob.edge or ob.modes.shape[1] < 2:
                out.append(ob)
                continue
            key = (ob.track_id, ob.t0)
            kept = self._cache.get(key)
            if kept is None or not np.array_equal(kept[0], ob.modes):
                kept = (ob.modes, self.keep(ob, modes).modes)
            cache[key] = kept
            out.append(ob if kept[1] is ob.modes else replace(ob, modes=kept[1]))
        self._cache = cache
        return out

    def keep(self, ob: Obstacle, modes_kept: int | None = None) -> Obstacle:
        """One obstacle with its (first ``modes_kept``) forecast modes kept to their
        lanes, or as it is."""
        if modes_kept is not None and modes_kept < len(ob.modes):
            sub = replace(ob, modes=ob.modes[:modes_kept])
            top = self.keep(sub)
            if top is sub:
                return ob
            return replace(ob, modes=np.concatenate([top.modes, ob.modes[modes_kept:]]))
        modes = ob.modes
        heading = _directions(modes, ob.yaw)  # (M, T, 2) unit
        yaw = np.array([[np.cos(ob.yaw), np.sin(ob.yaw)]])
        origin = self._match(modes[0, :1], yaw)[0]
        if origin < 0:
            return ob
        c0, u0 = self._points[origin], self._directions[origin]
        offset = _cross(u0, modes[0, 0] - c0)
        flat = modes.reshape(-1, 2)
        match = self._along(flat, heading.reshape(-1, 2), int(self._lane[origin]))
        c, u = self._points[match], self._directions[match]
        along = np.einsum("nk,nk->n", flat - c, u)
        normal = np.stack([-u[:, 1], u[:, 0]], axis=1)
        kept = c + along[:, None] * u + offset * normal
        return replace(ob, modes=kept.reshape(modes.shape))

    def _match(self, xy: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """(n,) index of the nearest centre-line point within half a lane of each point
        whose direction agrees with its heading; −1 where there is none."""
        every = np.arange(len(self._points))
        best, found, _ = self._nearest(self._tree, every, xy, heading, self.half_width)
        return np.where(found, best, -1)

    def _along(self, xy: np.ndarray, heading: np.ndarray, lane: int) -> np.ndarray:
        """(n,) index of the centre-line point, on the lanes ahead of ``lane``, nearest to
        each of ``xy`` within a lane's width whose direction agrees with its heading, or
        of the nearest where none does."""
        if lane not in self._trees:
            self._trees[lane] = cKDTree(self._points[self._ahead[lane]])
        points = self._ahead[lane]
        best, found, nearest = self._nearest(
            self._trees[lane], points, xy, heading, 2.0 * self.half_width
        )
        return np.where(found, best, nearest)

    def _nearest(
        self, tree: cKDTree, points: np.ndarray, xy: np.ndarray, heading: np.ndarray, reach: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Of each point's ``CANDIDATES`` nearest among ``points`` (indices of centre-line
        points, ``tree`` over them): the nearest within ``reach`` whose direction agrees
        with its heading, whether there is one, and the nearest of all."""
        k = min(CANDIDATES, len(points))
        dist, idx = tree.query(xy, k=k)
        dist, idx = dist.reshape(len(xy), k), points[idx.reshape(len(xy), k)]
        ok = np.einsum("nkd,nd->nk", self._directions[idx], heading) >= self.aligned_cos
        ok &= dist < reach
        rows = np.arange(len(xy))
        return idx[rows, np.argmax(ok, axis=1)], ok.any(axis=1), idx[:, 0]


def _lanes_ahead(locale: LocaleMap) -> dict[int, np.ndarray]:
    """Per lane id, the lanes a vehicle on it may drive on: from an approach lane or a
    connector, that approach and every connector and exit leaving it; from an exit
    lane, that lane."""
    ahead: dict[int, set[int]] = {lane.id: {lane.id} for lane in locale.lanes}
    for mv in locale.movements:
        approach = mv.lanes[0]
        siblings = [m.lanes for m in locale.movements if m.lanes[0] == approach]
        group = {lane for lanes in siblings for lane in lanes}
        ahead[approach] |= group
        ahead[mv.lanes[1]] |= group
    return {k: np.array(sorted(v)) for k, v in ahead.items()}


def _directions(modes: np.ndarray, yaw: float) -> np.ndarray:
    """(M, T, 2) unit directions of travel along each mode (forward differences, the
    last sample its predecessor's); a still sample takes the last moving one's, and
    before any, the box's ``yaw``."""
    d = np.diff(modes, axis=1)
    d = np.concatenate([d, d[:, -1:]], axis=1)
    norm = np.hypot(d[..., 0], d[..., 1])
    moving = norm > STILL_M
    unit = d / np.maximum(norm, 1e-12)[..., None]
    steps = np.arange(modes.shape[1])
    last = np.maximum.accumulate(np.where(moving, steps, -1), axis=1)  # (M, T)
    rows = np.arange(len(modes))[:, None]
    out = unit[rows, np.maximum(last, 0)]
    out[last < 0] = (np.cos(yaw), np.sin(yaw))
    return out


def _cross(u: np.ndarray, v: np.ndarray) -> float:
    return float(u[0] * v[1] - u[1] * v[0])


def _sampled(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, 2) points every ``STEP_M`` along ``poly`` and their (P, 2) unit directions."""
    seg = np.hypot(*np.diff(poly, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.append(np.arange(0.0, arc[-1], STEP_M), arc[-1])
    pts = np.stack([np.interp(s, arc, poly[:, 0]), np.interp(s, arc, poly[:, 1])], axis=1)
    d = np.gradient(pts, axis=0)
    return pts, d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
