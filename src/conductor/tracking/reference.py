"""Per-track reference tracker: the same math as :class:`BatchedTracker`, in loops.

Each track is an object with its own state and covariance; predict and update loop
over tracks, and the association computes the GIoU of every pair one at a time
(with scipy's Qhull for the enclosing hull, an independent implementation), the way
stock AB3DMOT does. Tests use it to prove the batched tracker gives the same tracks;
the benchmark uses it to measure the speed-up.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import ConvexHull

from conductor.core.contracts import Detections, Tracks
from conductor.core.geometry import bev_corners, convex_intersection_area, wrap_angle
from conductor.tracking import kalman
from conductor.tracking.association import gate_radii, lateral_gate_radii, within_gate
from conductor.tracking.config import TrackerConfig
from conductor.tracking.tracker import clean_detections


class _Track:
    def __init__(
        self, tid: int, box: np.ndarray, label: int, score: float, t: float, cfg: TrackerConfig
    ):
        x, p = kalman.initial_state(box[None], cfg)
        self.id, self.x, self.p = tid, x[0], p[0]
        self.score = score
        self.label, self.hits, self.age, self.misses = label, 1, 1, 0
        self.streak = 1
        self.confirmed = cfg.min_hits <= 1
        self.last_observed = t

    def box(self) -> np.ndarray:
        return np.array([*self.x[:3], *self.x[4:7], self.x[3]])

    def predict(self, dt: float, cfg: TrackerConfig) -> None:
        f = kalman.transition(dt)
        self.x = f @ self.x
        self.x[3] = wrap_angle(self.x[3])
        self.p = f @ self.p @ f.T + kalman.process_noise(dt, cfg)

    def update(self, box: np.ndarray, cfg: TrackerConfig) -> None:
        z = kalman.measurement(box[None])[0]
        z[3] = kalman.correct_orientation(np.array([self.x[3]]), np.array([z[3]]))[0]
        hm = kalman.H
        y = z - hm @ self.x
        y[3] = wrap_angle(y[3])
        r = kalman.measurement_noise(cfg)
        s = hm @ self.p @ hm.T + r
        k = np.linalg.solve(s, (self.p @ hm.T).T).T
        self.x = self.x + k @ y
        self.x[3] = wrap_angle(self.x[3])
        self.x = kalman.align_heading_with_velocity(self.x[None], cfg.heading_from_velocity_speed)[
            0
        ]
        i_kh = np.eye(kalman.DIM_X) - k @ hm
        self.p = i_kh @ self.p @ i_kh.T + k @ r @ k.T


def pair_giou(a: np.ndarray, b: np.ndarray) -> float:
    ca = bev_corners(a[None].astype(np.float64))
    cb = bev_corners(b[None].astype(np.float64))
    inter = float(convex_intersection_area(ca, cb)[0])
    union = a[3] * a[4] + b[3] * b[4] - inter
    hull = ConvexHull(np.concatenate([ca[0], cb[0]])).volume
    return inter / union - (hull - union) / hull


class ReferenceTracker:
    """Loop-per-track AB3DMOT with the batched tracker's configuration and outputs."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.tracks: list[_Track] = []
        self._next_id = 1
        self._t: float | None = None

    def update(self, detections: Detections | np.ndarray, t: float) -> Tracks:
        cfg = self.config
        boxes, labels, scores, _ = clean_detections(detections)
        if self._t is not None:
            for trk in self.tracks:
                trk.predict(t - self._t, cfg)
        self._t = t
        m, n = len(self.tracks), len(boxes)
        cost = np.full((m, n), 1e6)
        for i, trk in enumerate(self.tracks):
            tb = trk.box()
            since, hits, velocity = (
                np.array([t - trk.last_observed]),
                np.array([trk.hits]),
                trk.x[None, 7:9],
            )
            gate = gate_radii(cfg, hits, since)
            lateral = lateral_gate_radii(cfg, hits, since, velocity, gate)
            inside = within_gate((boxes[:, :2] - tb[:2])[None], gate, lateral, velocity)[0]
            for j in range(n):
                if inside[j]:
                    cost[i, j] = 1.0 - pair_giou(tb, boxes[j])
        matched_t: set[int] = set()
        matched_d: set[int] = set()
        if m and n:
            for i, j in zip(*linear_sum_assignment(cost), strict=True):
                if cost[i, j] <= 1.0 - cfg.giou_threshold:
                    trk = self.tracks[i]
                    trk.update(boxes[j], cfg)
                    trk.label, trk.hits, trk.misses, trk.last_observed = (
                        int(labels[j]),
                        trk.hits + 1,
                        0,
                        t,
                    )
                    trk.streak += 1
                    a = cfg.score_smoothing
                    trk.score = a * float(scores[j]) + (1.0 - a) * trk.score
                    matched_t.add(int(i))
                    matched_d.add(int(j))
        for i, trk in enumerate(self.tracks):
            if i not in matched_t:
                trk.misses += 1
                trk.streak = 0
            trk.age += 1
            count = trk.streak if cfg.confirm_on == "streak" else trk.hits
            trk.confirmed = trk.confirmed or count >= cfg.min_hits
        self.tracks = [trk for trk in self.tracks if trk.misses <= cfg.max_age]
        for j in range(n):
            if j not in matched_d:
                self.tracks.append(
                    _Track(self._next_id, boxes[j], int(labels[j]), float(scores[j]), t, cfg)
                )
                self._next_id += 1
        return self.output()

    def output(self) -> Tracks:
        out = [
            trk
            for trk in self.tracks
            if trk.confirmed and trk.misses <= self.config.output_coasting
        ]
        return Tracks(
            ids=np.array([trk.id for trk in out], np.int64),
            boxes=np.array([trk.box() for trk in out], np.float32).reshape(-1, 7),
            velocities=np.array([trk.x[7:10] for trk in out], np.float32).reshape(-1, 3),
            position_var=np.array([trk.p[0, 0] + trk.p[1, 1] for trk in out], np.float32),
            ages=np.array([trk.age for trk in out], np.int32),
            hits=np.array([trk.hits for trk in out], np.int32),
            last_observed=np.array([trk.last_observed for trk in out], np.float64),
            labels=np.array([trk.label for trk in out], np.int8),
            scores=np.clip([trk.score for trk in out], 0.0, 1.0).astype(np.float32),
        )
