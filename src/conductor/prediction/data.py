"""Prediction data from simulator traffic: logs, lane segments, agent-centric samples.

A :class:`TrajectoryLog` holds every vehicle's state at 10 Hz over a run (traffic
only, no LiDAR). A sample is one agent at one time: 1 s of history (11 steps, the
current one last), 5 s of future (50 steps), its nearest neighbours' histories
(parked vehicles included) and the nearest lane centre-line segments, all in the
agent-centric frame (origin at the agent, x along its heading). Missing steps are
masked, never filled with made-up values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from conductor.sim.config import SimConfig
from conductor.sim.locale_map import LocaleMap
from conductor.sim.simulator import LocaleSimulator

HISTORY = 11
FUTURE = 50
AGENT_FEATURES = 9  # x, y, cos, sin, vx, vy, length, width, valid
LANE_POINTS = 16
LANE_SPACING = 2.0  # metres between lane points (a segment spans 30 m)
LANE_FEATURES = 5  # x, y, dx, dy, valid


@dataclass(frozen=True)
class TrajectoryLog:
    """states (T, V, 6): x, y, yaw, speed, length, width; valid (T, V); ids (V,)."""

    states: np.ndarray
    valid: np.ndarray
    ids: np.ndarray
    parked: np.ndarray  # (P, 7) boxes
    lanes: np.ndarray  # (S, LANE_POINTS, 2) segments, locale frame
    dt: float = 0.1


def lane_segments(locale: LocaleMap) -> np.ndarray:
    """Every lane resampled every 2 m and cut into 16-point segments (NaN padded)."""
    segments = []
    for lane in locale.lanes:
        pts = lane.polyline
        seg_len = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        s = np.arange(0.0, cum[-1] + 1e-9, LANE_SPACING)
        xy = np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])
        for start in range(0, len(xy) - 1, LANE_POINTS - 1):
            chunk = xy[start : start + LANE_POINTS]
            padded = np.full((LANE_POINTS, 2), np.nan)
            padded[: len(chunk)] = chunk
            segments.append(padded)
    return np.asarray(segments)


def record_log(config: SimConfig, seed: int, seconds: float) -> TrajectoryLog:
    """Run the traffic of ``config`` (no LiDAR) and log every vehicle at 10 Hz."""
    sim = LocaleSimulator(config, seed, lidar="rsu")  # same map and traffic as recordings
    locale, traffic = sim.locale, sim.traffic
    steps_per_frame = int(round(1.0 / (config.frame_rate * config.traffic.dt)))
    n_frames = int(round(seconds * config.frame_rate))
    columns: dict[int, int] = {}
    rows: list[tuple[int, int, np.ndarray]] = []
    for f in range(n_frames):
        state = traffic.state()
        speed = np.hypot(state.velocities[:, 0], state.velocities[:, 1])
        for k, vid in enumerate(state.ids):
            col = columns.setdefault(int(vid), len(columns))
            b = state.boxes[k]
            rows.append((f, col, np.array([b[0], b[1], b[6], speed[k], b[3], b[4]])))
        for _ in range(steps_per_frame):
            traffic.step()
    states = np.zeros((n_frames, len(columns), 6))
    valid = np.zeros((n_frames, len(columns)), dtype=bool)
    for f, col, s in rows:
        states[f, col] = s
        valid[f, col] = True
    ids = np.zeros(len(columns), np.int64)
    for vid, col in columns.items():
        ids[col] = vid
    return TrajectoryLog(states, valid, ids, locale.parked.copy(), lane_segments(locale))


@dataclass(frozen=True)
class Batch:
    """Agent-centric inputs of B samples (float32 tensors as numpy arrays).

    target (B, HISTORY, AGENT_FEATURES); neighbours (B, N, HISTORY, AGENT_FEATURES);
    lanes (B, L, LANE_POINTS, LANE_FEATURES); future (B, FUTURE, 2) with
    future_valid (B, FUTURE); origin (B, 3) x, y, yaw of each agent frame;
    speed (B,) current speed.
    """

    target: np.ndarray
    neighbours: np.ndarray
    lanes: np.ndarray
    future: np.ndarray
    future_valid: np.ndarray
    origin: np.ndarray
    speed: np.ndarray


def to_agent_frame(xy: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(..., 2) locale xy into the frame at origin (x, y, yaw)."""
    c, s = np.cos(origin[2]), np.sin(origin[2])
    d = xy - origin[:2]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def from_agent_frame(xy: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_agent_frame`."""
    c, s = np.cos(origin[2]), np.sin(origin[2])
    return np.stack(
        [c * xy[..., 0] - s * xy[..., 1] + origin[0], s * xy[..., 0] + c * xy[..., 1] + origin[1]],
        axis=-1,
    )


def agent_features(
    hist: np.ndarray, valid: np.ndarray, origin: np.ndarray, dt: float
) -> np.ndarray:
    """(..., H, 6) states [x, y, yaw, speed, l, w] -> (..., H, 9) agent-frame features."""
    out = np.zeros(hist.shape[:-1] + (AGENT_FEATURES,), np.float32)
    xy = to_agent_frame(hist[..., :2], origin)
    yaw = hist[..., 2] - origin[2]
    out[..., 0:2] = xy
    out[..., 2] = np.cos(yaw)
    out[..., 3] = np.sin(yaw)
    out[..., 4] = hist[..., 3] * np.cos(yaw)
    out[..., 5] = hist[..., 3] * np.sin(yaw)
    out[..., 6] = hist[..., 4]
    out[..., 7] = hist[..., 5]
    out[..., 8] = valid
    out[~valid] = 0.0
    return out


def lane_features(segments: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(L, P, 2) locale segments (NaN padded) -> (L, P, 5) agent-frame features."""
    xy = to_agent_frame(segments, origin)
    nxt = np.concatenate([xy[:, 1:], xy[:, -1:]], axis=1)
    out = np.zeros(segments.shape[:2] + (LANE_FEATURES,), np.float32)
    ok = np.isfinite(xy[..., 0])
    out[..., 0:2] = np.where(ok[..., None], xy, 0.0)
    d = np.where(np.isfinite(nxt), nxt - xy, 0.0)
    out[..., 2:4] = np.where(ok[..., None], d, 0.0)
    out[..., 4] = ok
    return out


def nearest_lanes(segments: np.ndarray, point: np.ndarray, count: int) -> np.ndarray:
    d = np.nanmin(np.hypot(segments[..., 0] - point[0], segments[..., 1] - point[1]), axis=1)
    order = np.argsort(d)[:count]
    return order


def build_sample(
    log: TrajectoryLog, frame: int, col: int, n_neighbours: int = 24, n_lanes: int = 48
) -> tuple[Any, ...]:
    """Features of agent ``col`` at ``frame`` (history must include the current step)."""
    t0 = frame - HISTORY + 1
    lo = max(t0, 0)
    hist = np.zeros((HISTORY, log.states.shape[2]))
    hvalid = np.zeros(HISTORY, dtype=bool)
    hist[lo - t0 :] = log.states[lo : frame + 1, col]
    hvalid[lo - t0 :] = log.valid[lo : frame + 1, col]
    cur = log.states[frame, col]
    origin = np.array([cur[0], cur[1], cur[2]])
    target = agent_features(hist, hvalid, origin, log.dt)
    # Neighbours: other vehicles present now, nearest first, plus parked ones.
    present = np.nonzero(log.valid[frame])[0]
    present = present[present != col]
    nb_states = np.zeros((0, HISTORY, 6))
    nb_valid = np.zeros((0, HISTORY), dtype=bool)
    if present.size:
        d = np.hypot(log.states[frame, present, 0] - cur[0], log.states[frame, present, 1] - cur[1])
        present = present[np.argsort(d)]
        nb_states = np.zeros((len(present), HISTORY, 6))
        nb_valid = np.zeros((len(present), HISTORY), dtype=bool)
        nb_states[:, lo - t0 :] = log.states[lo : frame + 1, present].transpose(1, 0, 2)
        nb_valid[:, lo - t0 :] = log.valid[lo : frame + 1, present].T
    if len(log.parked):
        pk = log.parked
        pstate = np.column_stack(
            [pk[:, 0], pk[:, 1], pk[:, 6], np.zeros(len(pk)), pk[:, 3], pk[:, 4]]
        )
        nb_states = np.concatenate([nb_states, np.repeat(pstate[:, None], HISTORY, axis=1)])
        nb_valid = np.concatenate([nb_valid, np.ones((len(pk), HISTORY), bool)])
    if len(nb_states):
        d_all = np.hypot(nb_states[:, -1, 0] - cur[0], nb_states[:, -1, 1] - cur[1])
        pick = np.argsort(d_all)[:n_neighbours]
        nb_states, nb_valid = nb_states[pick], nb_valid[pick]
    neighbours = np.zeros((n_neighbours, HISTORY, AGENT_FEATURES), np.float32)
    neighbours[: len(nb_states)] = agent_features(nb_states, nb_valid, origin, log.dt)
    lanes = np.zeros((n_lanes, LANE_POINTS, LANE_FEATURES), np.float32)
    pick = nearest_lanes(log.lanes, cur[:2], n_lanes)
    lanes[: len(pick)] = lane_features(log.lanes[pick], origin)
    fut_idx = np.arange(frame + 1, frame + 1 + FUTURE)
    in_range = fut_idx < log.states.shape[0]
    future = np.zeros((FUTURE, 2), np.float32)
    fvalid = np.zeros(FUTURE, dtype=bool)
    idx = fut_idx[in_range]
    fvalid[in_range] = log.valid[idx, col]
    future[in_range] = to_agent_frame(log.states[idx, col, :2], origin)
    future[~fvalid] = 0.0
    return target, neighbours, lanes, future, fvalid, origin, np.float32(cur[3])


def sample_index(log: TrajectoryLog, stride: int = 5, min_history: int = 2) -> np.ndarray:
    """(S, 2) (frame, column) pairs with some history and at least 1 s of future."""
    pairs: list[tuple[int, int]] = []
    frames = log.valid.shape[0]
    for f in range(HISTORY - 1, frames - 10, stride):
        cols = np.nonzero(log.valid[f])[0]
        past = log.valid[max(f - HISTORY + 1, 0) : f + 1, cols].sum(axis=0)
        future = log.valid[f + 1 : f + 11, cols].sum(axis=0)
        keep = (past >= min_history) & (future >= 10)
        pairs.extend((f, c) for c in cols[keep])
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def make_batch(logs: list[TrajectoryLog], picks: list[tuple[int, int, int]]) -> Batch:
    """Stack samples (log index, frame, column) into a :class:`Batch`."""
    parts = [build_sample(logs[i], f, c) for i, f, c in picks]
    return Batch(*(np.stack([p[k] for p in parts]) for k in range(7)))


def training_logs(seconds: float = 120.0) -> list[tuple[str, SimConfig, int, float]]:
    """The training split: traffic seeds 1–6 of both study locales, sweep locales 0–23."""
    from conductor.sim.presets import preset, sweep_locale

    runs = [
        (f"{p}-s{s}", preset(p), s, seconds) for p in ("locale-a", "locale-b") for s in range(1, 7)
    ]
    runs += [(f"sweep-{i:03d}", sweep_locale(i), 1000 + i, seconds / 2) for i in range(24)]
    return runs


def validation_logs(
    preset_name: str, seeds: tuple[int, ...], seconds: float
) -> list[tuple[str, SimConfig, int, float]]:
    """Held-out traffic seeds of a preset, or held-out sweep geometries for 'sweep'."""
    from conductor.sim.presets import preset, sweep_locale

    if preset_name == "sweep":
        return [(f"sweep-{i:03d}", sweep_locale(i), 1000 + i, seconds) for i in seeds]
    return [(f"{preset_name}-s{s}", preset(preset_name), s, seconds) for s in seeds]
