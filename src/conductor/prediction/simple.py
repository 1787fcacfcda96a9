"""Single-mode predictors: constant velocity and stationary (DESIGN.md §4.4).

Both return a :class:`Forecast` with one mode of probability 1, waypoints every
``dt`` for ``steps`` steps after the track's time, in the locale frame.
"""

from __future__ import annotations

import numpy as np

from conductor.core.contracts import Forecast, PredictionSource, Tracks

HORIZON_STEPS = 50
DT = 0.1
STATIONARY_SPEED = 2.0  # m/s: below it an object is predicted to stay


def _single_mode(
    tracks: Tracks, xy: np.ndarray, source: PredictionSource, t_origin: float, dt: float
) -> Forecast:
    return Forecast(
        track_ids=tracks.ids.copy(),
        trajectories=xy[:, None].astype(np.float32),
        probabilities=np.ones((len(tracks), 1), np.float32),
        source=np.full(len(tracks), source, np.int8),
        t_origin=t_origin,
        dt=dt,
    )


def constant_velocity(
    tracks: Tracks, t_origin: float, steps: int = HORIZON_STEPS, dt: float = DT
) -> Forecast:
    """Extrapolate every track's position with its filtered velocity."""
    k = np.arange(1, steps + 1, dtype=np.float64) * dt
    xy = (
        tracks.boxes[:, None, :2].astype(np.float64)
        + tracks.velocities[:, None, :2] * k[None, :, None]
    )
    return _single_mode(tracks, xy, PredictionSource.LINEAR, t_origin, dt)


def stationary(
    tracks: Tracks, t_origin: float, steps: int = HORIZON_STEPS, dt: float = DT
) -> Forecast:
    """Every track stays where it is."""
    xy = np.repeat(tracks.boxes[:, None, :2], steps, axis=1)
    return _single_mode(tracks, xy, PredictionSource.STATIONARY, t_origin, dt)


def is_stationary(tracks: Tracks, threshold: float = STATIONARY_SPEED) -> np.ndarray:
    return np.asarray(np.hypot(tracks.velocities[:, 0], tracks.velocities[:, 1]) < threshold)
