"""The batched AB3DMOT tracker: every stage an array operation over all tracks.

``update(detections, t)`` runs, in order: predict all tracks to ``t`` (explicit dt),
gate + GIoU cost + Hungarian, batched Kalman update of the matched tracks, births
from unmatched detections, ageing and deletion, and history bookkeeping. Detections
with non-finite values are dropped and counted, never reaching the filter. A
non-finite or non-increasing ``t`` raises :class:`TimeOrderError` before any state
changes; a pause longer than ``max_gap_s`` restarts tracking (no track survives it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from conductor.core.clock import Clock, WallClock
from conductor.core.contracts import Detections, Tracks
from conductor.core.errors import TimeOrderError
from conductor.tracking import association, kalman
from conductor.tracking.config import TrackerConfig


@dataclass
class TrackerStats:
    """Cost drivers of the last update (for the controller's c_track(M)) and counters."""

    tracks: int = 0  # M after the update (all live tracks)
    detections: int = 0
    update_ms: float = 0.0
    rejected_detections: int = 0
    births: int = 0
    deaths: int = 0


@dataclass
class TrackHistory:
    """(M, H) ring of past states per track, newest last: t, x, y, yaw, speed."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    valid: np.ndarray


@dataclass
class _State:
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    x: np.ndarray = field(default_factory=lambda: np.zeros((0, kalman.DIM_X)))
    p: np.ndarray = field(default_factory=lambda: np.zeros((0, kalman.DIM_X, kalman.DIM_X)))
    labels: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))  # TrackerConfig.score_smoothing
    hits: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    streak: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    ages: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    misses: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    confirmed: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    last_observed: np.ndarray = field(default_factory=lambda: np.zeros(0))
    hist: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 5)))  # t, x, y, yaw, v
    hist_valid: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))

    def take(self, keep: np.ndarray) -> None:
        for name in self.__dataclass_fields__:
            setattr(self, name, getattr(self, name)[keep])


def clean_detections(
    det: Detections | np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(boxes, labels, scores, rejected): boxes with NaN/inf or non-positive sizes, or a
    score that is not a number in [0, 1], removed (bare boxes score 1)."""
    if isinstance(det, Detections):
        boxes, labels = det.boxes, det.labels
        scores = np.asarray(det.scores, np.float64)
    else:
        boxes = np.asarray(det, dtype=np.float64).reshape(-1, 7)
        labels = np.zeros(len(boxes), np.int8)
        scores = np.ones(len(boxes))
    ok = np.all(np.isfinite(boxes), axis=1) & np.all(boxes[:, 3:6] > 0, axis=1)
    ok &= np.isfinite(scores) & (scores >= 0) & (scores <= 1)
    return boxes[ok].astype(np.float64), labels[ok], scores[ok], int((~ok).sum())


class BatchedTracker:
    """Vectorized AB3DMOT. Randomness: none. Time: passed in; the clock only measures."""

    def __init__(self, config: TrackerConfig | None = None, clock: Clock | None = None) -> None:
        self.config = config or TrackerConfig()
        self.clock = clock or WallClock()
        self.stats = TrackerStats()
        self._s = _State(
            hist=np.zeros((0, self.config.history_steps, 5)),
            hist_valid=np.zeros((0, self.config.history_steps), bool),
        )
        self._next_id = 1
        self._t: float | None = None

    def __len__(self) -> int:
        return int(self._s.ids.shape[0])

    # ------------------------------------------------------------------ update
    def update(self, detections: Detections | np.ndarray, t: float) -> Tracks:
        """Advance to scene time ``t`` and absorb ``detections``; returns output tracks."""
        start = self.clock.now()
        cfg = self.config
        if not math.isfinite(t):
            raise TimeOrderError(f"update time is not finite: {t}")
        if self._t is not None and t <= self._t:
            raise TimeOrderError(f"update times must increase: {t} after {self._t}")
        boxes, labels, scores, rejected = clean_detections(detections)
        if self._t is not None and t - self._t > cfg.max_gap_s:
            # Every track would have coasted out long ago: start over (ids keep counting).
            self.stats = replace(self.stats, deaths=self.stats.deaths + len(self))
            self._s.take(np.zeros(len(self), bool))
        s = self._s
        if self._t is not None and len(s.ids):
            s.x, s.p = kalman.predict(s.x, s.p, t - self._t, cfg)
        self._t = t
        since = t - s.last_observed
        gates = association.gate_radii(cfg, s.hits, since)
        velocities = s.x[:, 7:9]
        lateral = association.lateral_gate_radii(cfg, s.hits, since, velocities, gates)
        cost = association.cost_matrix(self._track_boxes(), boxes, gates, lateral, velocities)
        matches, unmatched_t, unmatched_d = association.assign(cost, cfg.giou_threshold)
        ti, di = matches[:, 0], matches[:, 1]
        if len(matches):
            x_new, s.p[ti] = kalman.update(s.x[ti], s.p[ti], kalman.measurement(boxes[di]), cfg)
            s.x[ti] = kalman.align_heading_with_velocity(x_new, cfg.heading_from_velocity_speed)
            s.labels[ti] = labels[di]
            a = cfg.score_smoothing
            s.scores[ti] = a * scores[di] + (1.0 - a) * s.scores[ti]
            s.hits[ti] += 1
            s.streak[ti] += 1
            s.misses[ti] = 0
            s.last_observed[ti] = t
        s.misses[unmatched_t] += 1
        s.streak[unmatched_t] = 0
        s.ages += 1
        s.confirmed |= (s.streak if cfg.confirm_on == "streak" else s.hits) >= cfg.min_hits
        dead = s.misses > cfg.max_age
        deaths = int(dead.sum())
        if deaths:
            s.take(~dead)
        self._birth(boxes[unmatched_d], labels[unmatched_d], scores[unmatched_d], t)
        self._record_history(t)
        self.stats = TrackerStats(
            tracks=len(self),
            detections=len(boxes),
            update_ms=(self.clock.now() - start) * 1e3,
            rejected_detections=self.stats.rejected_detections + rejected,
            births=self.stats.births + len(unmatched_d),
            deaths=self.stats.deaths + deaths,
        )
        return self.output()

    def _birth(self, boxes: np.ndarray, labels: np.ndarray, scores: np.ndarray, t: float) -> None:
        n = len(boxes)
        if n == 0:
            return
        s = self._s
        x0, p0 = kalman.initial_state(boxes, self.config)
        h = self.config.history_steps
        s.ids = np.concatenate([s.ids, np.arange(self._next_id, self._next_id + n)])
        self._next_id += n
        s.x = np.concatenate([s.x, x0])
        s.p = np.concatenate([s.p, p0])
        s.labels = np.concatenate([s.labels, labels.astype(np.int8)])
        s.scores = np.concatenate([s.scores, scores.astype(np.float64)])
        s.hits = np.concatenate([s.hits, np.ones(n, np.int32)])
        s.streak = np.concatenate([s.streak, np.ones(n, np.int32)])
        s.ages = np.concatenate([s.ages, np.ones(n, np.int32)])
        s.misses = np.concatenate([s.misses, np.zeros(n, np.int32)])
        s.confirmed = np.concatenate([s.confirmed, np.full(n, self.config.min_hits <= 1)])
        s.last_observed = np.concatenate([s.last_observed, np.full(n, t)])
        s.hist = np.concatenate([s.hist, np.zeros((n, h, 5))])
        s.hist_valid = np.concatenate([s.hist_valid, np.zeros((n, h), bool)])

    def _record_history(self, t: float) -> None:
        s = self._s
        s.hist = np.roll(s.hist, -1, axis=1)
        s.hist_valid = np.roll(s.hist_valid, -1, axis=1)
        speed = np.hypot(s.x[:, 7], s.x[:, 8])
        s.hist[:, -1] = np.column_stack(
            [np.full(len(s.ids), t), s.x[:, 0], s.x[:, 1], s.x[:, 3], speed]
        )
        s.hist_valid[:, -1] = True

    # ------------------------------------------------------------------ queries
    def _track_boxes(self) -> np.ndarray:
        x = self._s.x
        return np.column_stack([x[:, :3], x[:, 4:7], x[:, 3]])

    def output(self) -> Tracks:
        """Confirmed tracks observed in the last ``1 + output_coasting`` updates."""
        s = self._s
        keep = s.confirmed & (s.misses <= self.config.output_coasting)
        pos_var = s.p[:, 0, 0] + s.p[:, 1, 1]
        return Tracks(
            ids=s.ids[keep].astype(np.int64),
            boxes=self._track_boxes()[keep].astype(np.float32),
            velocities=s.x[keep, 7:10].astype(np.float32),
            position_var=pos_var[keep].astype(np.float32),
            ages=s.ages[keep].astype(np.int32),
            hits=s.hits[keep].astype(np.int32),
            last_observed=s.last_observed[keep].astype(np.float64),
            labels=s.labels[keep].astype(np.int8),
            scores=np.clip(s.scores[keep], 0.0, 1.0).astype(np.float32),
        )

    def history(self, track_ids: np.ndarray | None = None) -> TrackHistory:
        """Past states of the given tracks (default: all live tracks), oldest first."""
        s = self._s
        if track_ids is None:
            rows = np.arange(len(s.ids))
        else:
            lookup = {int(i): r for r, i in enumerate(s.ids)}
            rows = np.array([lookup[int(i)] for i in track_ids], dtype=np.int64)
        h = s.hist[rows]
        return TrackHistory(
            h[..., 0], h[..., 1], h[..., 2], h[..., 3], h[..., 4], s.hist_valid[rows]
        )
