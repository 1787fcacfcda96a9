"""Mechanism 2: prediction cache per track id and the divergence gate (paper eq. 3).

A cached forecast is *divergent* when its most probable mode, evaluated at the
current time, is farther from the Kalman-filtered position than max(d_floor, v·τ),
or its heading differs from the track's by more than θ_thr (wrapped to [−π, π]), or
it is older than ``max_age`` updates. New tracks have no cache and are divergent.
Entries of tracks that died are evicted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from conductor.core.contracts import Tracks
from conductor.core.geometry import wrap_angle


@dataclass(frozen=True)
class DivergenceConfig:
    d_floor: float = 0.5
    tau: float = 0.1
    heading_threshold: float = np.deg2rad(10.0)
    max_age: int = 10


@dataclass
class CachedForecast:
    modes: np.ndarray  # (K, T, 2) locale frame
    probabilities: np.ndarray  # (K,)
    t_origin: float
    dt: float
    source: int
    age: int = 0

    def at(self, t: float) -> tuple[np.ndarray, float]:
        """Position and heading of the most probable mode at time ``t``."""
        traj = self.modes[int(np.argmax(self.probabilities))]
        s = (t - self.t_origin) / self.dt - 1.0  # index of waypoint at t
        i = int(np.clip(np.floor(s), 0, len(traj) - 2))
        f = float(np.clip(s - i, 0.0, 1.0)) if s >= 0 else 0.0
        if s < 0:  # before the first waypoint: between the origin estimate and waypoint 0
            pos = traj[0]
        else:
            pos = traj[i] + f * (traj[i + 1] - traj[i])
        step = traj[i + 1] - traj[i]
        heading = float(np.arctan2(step[1], step[0])) if np.hypot(*step) > 1e-3 else float("nan")
        return pos, heading

    def retimed(self, t: float) -> np.ndarray:
        """(K, T, 2) modes re-anchored at ``t``: waypoint j lies at t + (j + 1)·dt.

        A forecast made at ``t_origin`` is shifted by the whole steps elapsed since;
        the waypoints past its horizon continue each mode's last step (constant
        velocity), so a reused forecast keeps the world model's time convention.
        """
        shift = int(round((t - self.t_origin) / self.dt))
        if shift <= 0:
            return self.modes.copy()
        steps = self.modes.shape[1]
        last_step = self.modes[:, -1] - self.modes[:, -2] if steps > 1 else 0.0 * self.modes[:, -1]
        kept = self.modes[:, min(shift, steps) :]
        extra = steps - kept.shape[1]
        first = 1 + max(0, shift - steps)
        ahead = np.arange(first, first + extra, dtype=self.modes.dtype)[None, :, None]
        tail = self.modes[:, -1:] + ahead * last_step[:, None, :]
        return np.concatenate([kept, tail], axis=1).astype(self.modes.dtype)


@dataclass
class PredictionCache:
    config: DivergenceConfig = field(default_factory=DivergenceConfig)
    entries: dict[int, CachedForecast] = field(default_factory=dict)

    def divergent(self, tracks: Tracks, t: float) -> np.ndarray:
        """(M,) bool per track of ``tracks`` at time ``t``."""
        cfg = self.config
        out = np.ones(len(tracks), dtype=bool)
        for k, tid in enumerate(tracks.ids):
            entry = self.entries.get(int(tid))
            if entry is None or entry.age >= cfg.max_age:
                continue
            pos, heading = entry.at(t)
            obs = tracks.boxes[k, :2].astype(np.float64)
            v = float(np.hypot(*tracks.velocities[k, :2]))
            far = np.hypot(*(pos - obs)) > max(cfg.d_floor, v * cfg.tau)
            turned = (
                np.isfinite(heading)
                and abs(float(wrap_angle(heading - tracks.boxes[k, 6]))) > cfg.heading_threshold
            )
            out[k] = bool(far or turned)
        return out

    def store(self, track_id: int, forecast: CachedForecast) -> None:
        self.entries[int(track_id)] = forecast

    def get(self, track_id: int) -> CachedForecast:
        """The cached forecast of a track (KeyError if it has none)."""
        return self.entries[int(track_id)]

    def age_and_evict(self, live_ids: np.ndarray, refreshed: np.ndarray | None = None) -> None:
        """Called once per update: dead tracks leave, the other entries age by one but
        those ``refreshed`` (stored this update), which stay at age 0."""
        live = {int(i) for i in live_ids}
        fresh = set() if refreshed is None else {int(i) for i in refreshed}
        self.entries = {k: v for k, v in self.entries.items() if k in live}
        for tid, entry in self.entries.items():
            entry.age = 0 if tid in fresh else entry.age + 1
