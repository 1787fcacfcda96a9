"""Constant-velocity Kalman filter over all tracks at once.

State ``[x, y, z, yaw, l, w, h, vx, vy, vz]`` (metres, radians, m/s), measurement
the detected box ``[x, y, z, yaw, l, w, h]``. Predict and update are array
operations over the (M, 10) states and (M, 10, 10) covariances. Before an update the
measured heading is flipped by π when it points more than 90° away from the track
(AB3DMOT's orientation correction), so a detector's front/back ambiguity never
makes the filter turn a car around.
"""

from __future__ import annotations

import numpy as np

from conductor.core.geometry import wrap_angle
from conductor.tracking.config import TrackerConfig

DIM_X = 10
DIM_Z = 7
H = np.hstack([np.eye(DIM_Z), np.zeros((DIM_Z, DIM_X - DIM_Z))])


def transition(dt: float) -> np.ndarray:
    f = np.eye(DIM_X)
    f[0, 7] = f[1, 8] = f[2, 9] = dt
    return f


def process_noise(dt: float, cfg: TrackerConfig) -> np.ndarray:
    """Discrete white-acceleration noise for (position, velocity), random walks otherwise."""
    q = np.zeros((DIM_X, DIM_X))
    a2 = cfg.accel_sd**2
    for p, v in ((0, 7), (1, 8), (2, 9)):
        q[p, p] = a2 * dt**4 / 4
        q[p, v] = q[v, p] = a2 * dt**3 / 2
        q[v, v] = a2 * dt**2
    q[3, 3] = (cfg.yaw_rate_sd * dt) ** 2
    for i in (4, 5, 6):
        q[i, i] = (cfg.size_drift_sd * dt) ** 2
    return q


def measurement_noise(cfg: TrackerConfig) -> np.ndarray:
    return np.diag([cfg.meas_pos_sd**2] * 3 + [cfg.meas_yaw_sd**2] + [cfg.meas_size_sd**2] * 3)


def initial_state(boxes: np.ndarray, cfg: TrackerConfig) -> tuple[np.ndarray, np.ndarray]:
    """States and covariances of new tracks born from (N, 7) boxes (velocity 0)."""
    x = np.zeros((len(boxes), DIM_X))
    x[:, :3] = boxes[:, :3]
    x[:, 3] = boxes[:, 6]
    x[:, 4:7] = boxes[:, 3:6]
    p0 = np.diag(
        [cfg.init_pos_sd**2] * 3
        + [cfg.meas_yaw_sd**2 * 4]
        + [cfg.meas_size_sd**2 * 4] * 3
        + [cfg.init_vel_sd**2] * 3
    )
    return x, np.repeat(p0[None], len(boxes), axis=0)


def predict(
    x: np.ndarray, p: np.ndarray, dt: float, cfg: TrackerConfig
) -> tuple[np.ndarray, np.ndarray]:
    f = transition(dt)
    x = x @ f.T
    x[:, 3] = wrap_angle(x[:, 3])
    p = f @ p @ f.T + process_noise(dt, cfg)
    return x, p


def measurement(boxes: np.ndarray) -> np.ndarray:
    """(N, 7) boxes (x, y, z, l, w, h, yaw) -> measurement order (x, y, z, yaw, l, w, h)."""
    return np.column_stack([boxes[:, :3], boxes[:, 6], boxes[:, 3:6]]).astype(np.float64)


def correct_orientation(track_yaw: np.ndarray, meas_yaw: np.ndarray) -> np.ndarray:
    """Measured headings flipped by π where they disagree with the track by > 90°."""
    diff = wrap_angle(meas_yaw - track_yaw)
    flipped = np.where(np.abs(diff) > np.pi / 2, meas_yaw + np.pi, meas_yaw)
    return np.asarray(wrap_angle(flipped))


def update(
    x: np.ndarray, p: np.ndarray, z: np.ndarray, cfg: TrackerConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update of (N, 10) states with (N, 7) measurements, batched."""
    z = z.copy()
    z[:, 3] = correct_orientation(x[:, 3], z[:, 3])
    innovation = z - x @ H.T
    innovation[:, 3] = wrap_angle(innovation[:, 3])
    r = measurement_noise(cfg)
    s = H @ p @ H.T + r  # (N, 7, 7)
    ph_t = p @ H.T  # (N, 10, 7)
    gain = np.linalg.solve(s, ph_t.transpose(0, 2, 1)).transpose(0, 2, 1)  # P H^T S^-1
    x = x + np.einsum("nij,nj->ni", gain, innovation)
    x[:, 3] = wrap_angle(x[:, 3])
    i_kh = np.eye(DIM_X)[None] - gain @ H
    p = i_kh @ p @ i_kh.transpose(0, 2, 1) + gain @ r @ gain.transpose(0, 2, 1)  # Joseph form
    return x, p


def align_heading_with_velocity(x: np.ndarray, min_speed: float) -> np.ndarray:
    """States whose heading points against their velocity (> 90°) turned by π.

    Applies only where the speed exceeds ``min_speed``: a detector that saw a car's
    back as its front at birth is corrected once the track moves.
    """
    x = x.copy()
    speed = np.hypot(x[:, 7], x[:, 8])
    course = np.arctan2(x[:, 8], x[:, 7])
    wrong = (speed > min_speed) & (np.abs(wrap_angle(course - x[:, 3])) > np.pi / 2)
    x[wrong, 3] = wrap_angle(x[wrong, 3] + np.pi)
    return x
