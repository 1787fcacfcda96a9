"""Mechanism 3: risk scores for scheduling fresh predictions (paper eq. 4).

r_i = v_i · exp(−d_i / d_scale) · ω_i · max(0, 1 − c_i / r_safe), with d_i the distance
to the nearest CAV, ω_i = 2 in RSU blind cells (else 1) and c_i the smallest
constant-velocity closest approach to any other tracked CAV over the horizon
(self excluded when i is itself a CAV). A scheduling heuristic, not a collision
risk estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RiskConfig:
    d_scale: float = 20.0
    r_safe: float = 5.0
    horizon_s: float = 5.0
    occlusion_weight: float = 2.0


def closest_approach(
    p: np.ndarray, v: np.ndarray, q: np.ndarray, u: np.ndarray, horizon: float
) -> np.ndarray:
    """(M, C) minimum distance over [0, horizon] between constant-velocity movers."""
    dp = p[:, None, :] - q[None, :, :]
    dv = v[:, None, :] - u[None, :, :]
    dv2 = np.sum(dv**2, axis=-1)
    t = np.where(dv2 > 1e-12, -np.sum(dp * dv, axis=-1) / np.maximum(dv2, 1e-12), 0.0)
    t = np.clip(t, 0.0, horizon)
    return np.linalg.norm(dp + dv * t[..., None], axis=-1)


def risk_scores(
    positions: np.ndarray,
    velocities: np.ndarray,
    cav_positions: np.ndarray,
    cav_velocities: np.ndarray,
    self_cav: np.ndarray,
    rsu_blind: np.ndarray,
    cfg: RiskConfig = RiskConfig(),
) -> np.ndarray:
    """(M,) risk of each track. self_cav (M,) is the CAV column index of a track that is
    itself a CAV, or -1."""
    m = len(positions)
    if m == 0 or len(cav_positions) == 0:
        return np.zeros(m)
    speed = np.hypot(velocities[:, 0], velocities[:, 1])
    dist = np.linalg.norm(positions[:, None] - cav_positions[None], axis=-1)
    ca = closest_approach(positions, velocities, cav_positions, cav_velocities, cfg.horizon_s)
    rows = np.nonzero(self_cav >= 0)[0]
    dist[rows, self_cav[rows]] = np.inf
    ca[rows, self_cav[rows]] = np.inf
    d = dist.min(axis=1)
    c = ca.min(axis=1)
    omega = np.where(rsu_blind, cfg.occlusion_weight, 1.0)
    return speed * np.exp(-d / cfg.d_scale) * omega * np.maximum(0.0, 1.0 - c / cfg.r_safe)
