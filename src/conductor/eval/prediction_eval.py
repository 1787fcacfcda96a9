"""``conductor eval prediction``: learned vs constant-velocity vs stationary.

Metrics at 1, 3 and 5 s (CMP's protocol: for the six modes the minimum is taken per
horizon): minADE/minFDE of the learned model, ADE/FDE of its top mode, of constant
velocity and of the stationary predictor; split into moving (v ≥ 2 m/s) and
stationary agents. Two sources of history: ground truth, and the tracker fed noisy
detections (position σ 0.2 m, yaw σ 3°, 10 % missed). Samples need a full 5 s of
ground-truth future.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from conductor.core.contracts import Detections
from conductor.prediction.data import (
    FUTURE,
    TrajectoryLog,
    from_agent_frame,
    make_batch,
    sample_index,
)
from conductor.prediction.predictor import LearnedPredictor, history_states
from conductor.tracking.tracker import BatchedTracker

HORIZONS = (10, 30, 50)  # steps: 1, 3, 5 s at 10 Hz


@dataclass
class _Errors:
    """Per-sample displacement (B, T) of each method, grouped by moving/stationary."""

    rows: dict[str, list[np.ndarray]] = field(default_factory=dict)

    def add(self, method: str, group: str, disp: np.ndarray) -> None:
        self.rows.setdefault(f"{group}/{method}", []).append(disp)

    def summary(self) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {}
        for key, parts in sorted(self.rows.items()):
            d = np.concatenate(parts)  # (N, T) or (N, K, T)
            res: dict[str, float] = {"n": float(d.shape[0])}
            for h in HORIZONS:
                sec = h // 10
                if d.ndim == 3:  # modes: min over modes per horizon
                    res[f"ade@{sec}s"] = float(d[:, :, :h].mean(-1).min(1).mean())
                    res[f"fde@{sec}s"] = float(d[:, :, h - 1].min(1).mean())
                else:
                    res[f"ade@{sec}s"] = float(d[:, :h].mean(-1).mean())
                    res[f"fde@{sec}s"] = float(d[:, h - 1].mean())
            out[key] = res
        return out


def _record(
    errors: _Errors,
    group: np.ndarray,
    gt: np.ndarray,
    modes: np.ndarray,
    probs: np.ndarray,
    cv: np.ndarray,
    still: np.ndarray,
) -> None:
    """gt (B, T, 2), modes (B, K, T, 2), cv/still (B, T, 2), all in the same frame."""
    multi = np.linalg.norm(modes - gt[:, None], axis=-1)
    top = multi[np.arange(len(gt)), probs.argmax(1)]
    for name, value in (("moving", group), ("stationary", ~group)):
        if value.any():
            errors.add("learned-6", name, multi[value])
            errors.add("learned-top", name, top[value])
            errors.add("constant-velocity", name, np.linalg.norm(cv - gt, axis=-1)[value])
            errors.add("stationary", name, np.linalg.norm(still - gt, axis=-1)[value])


def evaluate_ground_truth(
    predictor: LearnedPredictor,
    logs: list[TrajectoryLog],
    stride: int = 10,
    on_batch: Callable[[], None] | None = None,
) -> dict[str, dict[str, float]]:
    errors = _Errors()
    steps = np.arange(1, FUTURE + 1) * 0.1
    for i, log in enumerate(logs):
        predictor.lanes = log.lanes
        idx = sample_index(log, stride=stride)
        for start in range(0, len(idx), 128):
            chunk = idx[start : start + 128]
            batch = make_batch(logs, [(i, int(f), int(c)) for f, c in chunk])
            full = batch.future_valid.all(1)
            if not full.any():
                continue
            modes, probs = predictor.predict_batch(batch)
            speed = batch.speed.astype(np.float64)
            cv = np.zeros((len(speed), FUTURE, 2))
            cv[..., 0] = speed[:, None] * steps  # agent frame: x along the heading
            still = np.zeros_like(cv)
            _record(
                errors,
                (speed >= 2.0)[full],
                batch.future[full],
                modes[full],
                probs[full],
                cv[full],
                still[full],
            )
            if on_batch:
                on_batch()
    return errors.summary()


def evaluate_tracker(
    predictor: LearnedPredictor,
    logs: list[TrajectoryLog],
    seed: int = 0,
    stride: int = 5,
) -> dict[str, dict[str, float]]:
    """Histories from the tracker on noisy detections of the logged vehicles."""
    rng = np.random.default_rng(seed)
    errors = _Errors()
    steps = np.arange(1, FUTURE + 1) * 0.1
    for log in logs:
        predictor.lanes = log.lanes
        tracker = BatchedTracker()
        n_frames = log.states.shape[0]
        for f in range(n_frames - FUTURE):
            cols = np.nonzero(log.valid[f])[0]
            s = log.states[f, cols]
            keep = rng.uniform(size=len(cols)) >= 0.1
            boxes = np.column_stack(
                [
                    s[:, 0] + rng.normal(0, 0.2, len(s)),
                    s[:, 1] + rng.normal(0, 0.2, len(s)),
                    np.full(len(s), 0.8),
                    s[:, 4],
                    s[:, 5],
                    np.full(len(s), 1.6),
                    s[:, 2] + rng.normal(0, np.deg2rad(3), len(s)),
                ]
            )[keep].astype(np.float32)
            tracks = tracker.update(
                Detections(
                    boxes, np.ones(len(boxes), np.float32), np.zeros(len(boxes), np.int8), f * 0.1
                ),
                f * 0.1 + 0.1,
            )
            if f % stride or len(tracks) == 0 or f < 15:
                continue
            hist = tracker.history(tracks.ids)
            states, valid = history_states(
                tracks, hist.t, hist.x, hist.y, hist.yaw, hist.speed, hist.valid
            )
            # Match tracks to logged vehicles with a full future.
            full = log.valid[f + 1 : f + 1 + FUTURE, cols].all(0)
            if not full.any():
                continue
            gt_cols = cols[full]
            d = np.hypot(
                tracks.boxes[:, None, 0] - log.states[f, gt_cols, 0][None],
                tracks.boxes[:, None, 1] - log.states[f, gt_cols, 1][None],
            )
            ti, gi = linear_sum_assignment(np.where(d <= 2.0, d, 1e6))
            ok = d[ti, gi] <= 2.0
            ti, gi = ti[ok], gi[ok]
            if ti.size == 0:
                continue
            batch = predictor.batch(states, valid, ti)
            modes, probs = predictor.predict_batch(batch)
            world = np.stack([from_agent_frame(modes[k], batch.origin[k]) for k in range(len(ti))])
            gt = log.states[f + 1 : f + 1 + FUTURE, gt_cols[gi], :2].transpose(1, 0, 2)
            vel = tracks.velocities[ti, :2].astype(np.float64)
            pos = tracks.boxes[ti, :2].astype(np.float64)
            cv = pos[:, None] + vel[:, None] * steps[None, :, None]
            still = np.repeat(pos[:, None], FUTURE, axis=1)
            moving = np.hypot(vel[:, 0], vel[:, 1]) >= 2.0
            _record(errors, moving, gt, world, probs, cv, still)
    return errors.summary()
