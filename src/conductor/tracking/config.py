"""Tracker configuration (AB3DMOT defaults where the paper and its code give them)."""

from __future__ import annotations

from dataclasses import dataclass

from conductor.core.errors import ConfigError


@dataclass(frozen=True)
class TrackerConfig:
    """Lifecycle, gating and noise of the constant-velocity Kalman tracker.

    Noise standard deviations are in metres, radians and m/s; process noise scales
    with the explicit time step.
    """

    min_hits: int = 3
    # "streak": confirmed after min_hits consecutive matched updates, birth included
    # (SORT's and AB3DMOT's hit_streak); "hits": after min_hits matches in all (wave 1).
    confirm_on: str = "streak"
    max_age: int = 3
    gate_distance: float = 4.0  # metres between predicted and detected centres (the cap)
    # "time": the gate grows with the time since the track was last matched (below);
    # "fixed": gate_distance at every update whatever the time step (wave 1's gate).
    gate_scaling: str = "time"
    gate_floor: float = 1.5  # m: box-centre jitter allowed at any time step (dev seeds)
    gate_speed: float = 8.0  # m/s of velocity error a track with a measured velocity carries
    birth_gate_speed: float = 20.0  # m/s: a track matched once has no velocity yet
    # m/s a moving track may drift across its own velocity between matches: its gate is
    # then an ellipse, gate_floor + this × Δt across and the time gate along (a car does
    # not jump sideways into the next lane); None: a circle. Tracks matched more than
    # once moving at heading_from_velocity_speed or more; the time gate only.
    lateral_gate_speed: float | None = 2.0
    giou_threshold: float = -0.2  # AB3DMOT's threshold for cars
    meas_pos_sd: float = 0.2
    meas_yaw_sd: float = 0.06
    meas_size_sd: float = 0.15
    init_pos_sd: float = 1.0
    init_vel_sd: float = 10.0
    accel_sd: float = 3.0  # white-acceleration process noise, m/s²
    yaw_rate_sd: float = 0.6  # rad/s
    size_drift_sd: float = 0.05  # m/s
    heading_from_velocity_speed: float = 2.0  # m/s; above it heading follows the velocity
    history_steps: int = 12  # ≥ 1.1 s at 10 Hz
    output_coasting: int = 2  # also output confirmed tracks missed up to this many updates
    max_gap_s: float = 5.0  # a longer pause between updates restarts tracking
    # the track's confidence (Tracks.scores): its birth detection's score, then at each
    # matched update this share of the new detection's score and the rest of its own
    # (an exponential mean over about the last 1/share matches; a missed update keeps it)
    score_smoothing: float = 0.5

    def __post_init__(self) -> None:
        if self.min_hits < 1 or self.max_age < 0 or self.history_steps < 2:
            raise ConfigError("min_hits >= 1, max_age >= 0 and history_steps >= 2 required")
        if self.gate_distance <= 0:
            raise ConfigError("gate_distance must be positive")
        if self.confirm_on not in ("hits", "streak"):
            raise ConfigError(f"confirm_on must be 'hits' or 'streak', got {self.confirm_on!r}")
        if self.gate_scaling not in ("time", "fixed"):
            raise ConfigError(f"gate_scaling must be 'time' or 'fixed', got {self.gate_scaling!r}")
        gates = (self.gate_floor, self.gate_speed, self.birth_gate_speed)
        if not all(0 <= g < 1e6 for g in gates):
            raise ConfigError(f"gate_floor and the gate speeds must be in [0, 1e6), got {gates}")
        lateral = self.lateral_gate_speed
        if lateral is not None and not (0 <= lateral < 1e6):
            raise ConfigError(f"lateral_gate_speed must be None or in [0, 1e6), got {lateral}")
        if not (0 < self.score_smoothing <= 1):
            raise ConfigError(f"score_smoothing must be in (0, 1], got {self.score_smoothing}")
        if not (0 < self.max_gap_s < 1e6):
            raise ConfigError(f"max_gap_s must be in (0, 1e6) s, got {self.max_gap_s}")
