"""The blind overtake's manoeuvre: follow a slow lead, and pass it through the oncoming
lane only when that lane is clear for the whole pass.

- **The lead** is the vehicle the ego follows in its own lane. The ego knows it from
  its forward radar: its ground-truth position and speed (a vehicle a few metres ahead
  in the ego's lane is what any ego sensor sees; what the scenario hides is the
  oncoming lane behind it).
- **Following**: the intelligent driver model towards the lead (``idm_*``, the
  simulator's own traffic parameters with a longer headway), capped by the planner's
  command, so the ego slows behind the lead instead of braking for it.
- **Gap acceptance**: on every tick while the ego is within ``ready_gap_m`` of the
  lead's rear and the lead is at least ``min_speed_gain`` slower than the ego's
  target, the ego draws the pass it would drive from where it is: out into the
  oncoming lane over ``ramp_m``, beside the lead, and back over ``ramp_m`` once its rear
  is ``return_gap_m`` ahead of the lead's front (the planner's go plan against the
  lead at constant speed). It commits to that pass when the planner's
  time-synchronised check of that route, over the pass's duration plus
  ``accept_margin_s``, meets no obstacle it knows (the world model's forecasts and its
  own detections; a forecast is held at its last point beyond its horizon, which puts
  an oncoming car nearer than it will be). Once committed the route is fixed and the
  planner's brake rules apply to it.

Units: metres, seconds, m/s, m/s². The manoeuvre is a state machine over ticks; the
ego's and the lead's states are passed in.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from conductor.closedloop.planner import EgoState, Obstacle, Planner, PlannerConfig, Route
from conductor.core.errors import ConfigError
from conductor.sim.traffic import idm_accel

RADAR_TRACK_ID = -2  # the lead's obstacle id (the edge's and the detector's are ≥ 0)


@dataclass(frozen=True)
class OvertakeConfig:
    ready_gap_m: float = 15.0  # the ego considers passing within this of the lead's rear
    min_speed_gain: float = 2.0  # m/s: a lead this much slower than the target is passed
    offset_m: float = 3.5  # the oncoming lane's centre, left of the ego's (lane width)
    ramp_m: float = 12.0  # out and back: 3.5 m over 12 m, a 16° lane change
    return_gap_m: float = 3.0  # the ego's rear this far ahead of the lead's front
    accept_margin_s: float = 1.0  # the pass's duration is checked plus this
    max_pass_s: float = 12.0  # a pass that would take longer is not started
    same_direction_speed: float = 1.0  # m/s along the ego's lane: traffic it overtakes
    # the footprints' clearance the pass must keep from what it waits for (the planner
    # brakes at its own 0.3 m): a pass is not started beside an oncoming car
    accept_gap_m: float = 1.0
    idm_accel: float = 1.5
    idm_decel: float = 2.0
    idm_min_gap: float = 2.0
    idm_headway: float = 1.5

    def __post_init__(self) -> None:
        for name in ("ready_gap_m", "offset_m", "ramp_m", "max_pass_s", "idm_accel"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"OvertakeConfig.{name} must be positive")
        for name in (
            "min_speed_gain", "return_gap_m", "accept_margin_s", "idm_min_gap",
            "same_direction_speed", "accept_gap_m",
        ):  # fmt: skip
            if not getattr(self, name) >= 0:
                raise ConfigError(f"OvertakeConfig.{name} must be ≥ 0")
        if not (self.idm_decel > 0 and self.idm_headway > 0):
            raise ConfigError("OvertakeConfig: idm_decel and idm_headway must be positive")


@dataclass(frozen=True)
class Lead:
    """The vehicle ahead in the ego's lane, as the ego's radar gives it: its centre's
    arc position on the ego's movement, speed, footprint and pose."""

    s: float
    speed: float
    length: float
    width: float
    xy: tuple[float, float]
    yaw: float

    def obstacle(self, t: float, horizon_s: float, dt: float = 0.1) -> Obstacle:
        """The lead at constant speed along its heading, as an obstacle."""
        k = np.arange(0.0, horizon_s + 1e-9, dt)
        heading = np.array([np.cos(self.yaw), np.sin(self.yaw)])
        path = np.asarray(self.xy)[None] + (self.speed * k)[:, None] * heading[None]
        return Obstacle(
            RADAR_TRACK_ID, t, dt, path[None], False, (self.length, self.width), self.yaw
        )


@dataclass(frozen=True)
class Pass:
    """A pass: lateral knots (arc positions on the ego's movement) and the offsets to
    the left there."""

    knots: np.ndarray
    offsets: np.ndarray

    @property
    def end_s(self) -> float:
        """Where the ego is back on its lane's centre line."""
        return float(self.knots[-1])


class Overtake:
    """One ego's overtake of one lead; ``step`` once per tick before the planner."""

    def __init__(
        self,
        route_of: Callable[[tuple[np.ndarray, np.ndarray]], Route],
        planner_cfg: PlannerConfig,
        ego_size: tuple[float, float],
        config: OvertakeConfig = OvertakeConfig(),
    ) -> None:
        self.route_of = route_of  # the ego's route for lateral knots
        self.planner_cfg = planner_cfg
        self.ego_size = ego_size
        self.config = config
        self.committed: Pass | None = None

    def gap(self, ego: EgoState, lead: Lead) -> float:
        """Bumper to bumper from the ego's front to the lead's rear."""
        return lead.s - ego.s - (lead.length + self.ego_size[0]) / 2

    def follow_accel(self, ego: EgoState, lead: Lead, target: float) -> float:
        """IDM acceleration towards ``lead`` (inf once the pass is committed or the lead
        is behind the ego)."""
        if self.committed is not None or lead.s <= ego.s:
            return float("inf")
        c = self.config
        return idm_accel(
            max(ego.speed, 0.0), target, self.gap(ego, lead), lead.speed,
            c.idm_accel, c.idm_decel, c.idm_min_gap, c.idm_headway,
        )  # fmt: skip

    def _with_ego(self, ob: Obstacle, t: float, heading: float) -> bool:
        """The obstacle's most likely mode moves along ``heading`` faster than
        ``same_direction_speed`` over the next second."""
        now, later = ob.positions(np.array([t, t + 1.0]), 1)[0]
        along = float(np.dot(later - now, (np.cos(heading), np.sin(heading))))
        return along > self.config.same_direction_speed

    def plan(self, ego: EgoState, lead: Lead, target: float) -> tuple[Pass, float] | None:
        """The pass the ego would drive from where it is now, and its duration (None:
        it would take longer than ``max_pass_s``)."""
        c = self.config
        tau, s = self._go(ego, target)
        back = self._return_start(tau, s, lead)
        if back is None:
            return None
        back = max(back, ego.s + c.ramp_m)
        knots = np.array([ego.s, ego.s + c.ramp_m, back, back + c.ramp_m])
        offsets = np.array([0.0, c.offset_m, c.offset_m, 0.0])
        end = np.flatnonzero(s >= knots[-1])
        if not len(end):
            return None
        return Pass(knots, offsets), float(tau[end[0]])

    def extend(self, ego: EgoState, lead: Lead | None, target: float) -> Pass | None:
        """The committed pass with its return moved later if the ego, from where it is
        now, would not yet have cleared the lead there (it fell behind the plan, e.g.
        it braked); None: unchanged. Once the return has begun it is kept."""
        p = self.committed
        if p is None or lead is None or ego.s >= p.knots[2]:
            return None
        tau, s = self._go(ego, target)
        back = self._return_start(tau, s, lead)
        back = float(s[-1]) if back is None else back
        if back <= p.knots[2] + 1e-6:
            return None
        ramp = self.config.ramp_m
        self.committed = replace(p, knots=np.array([p.knots[0], p.knots[1], back, back + ramp]))
        return self.committed

    def _go(self, ego: EgoState, target: float) -> tuple[np.ndarray, np.ndarray]:
        """The go plan over ``max_pass_s``: times from now and the ego's arc positions."""
        tau = np.arange(0.0, self.config.max_pass_s + 1e-9, self.planner_cfg.step_s)
        v0 = max(ego.speed, 0.0)
        ramp = np.minimum(tau, max(target - v0, 0.0) / self.planner_cfg.accel)
        s = ego.s + v0 * ramp + 0.5 * self.planner_cfg.accel * ramp**2
        return tau, s + max(v0, target) * (tau - ramp)

    def _return_start(self, tau: np.ndarray, s: np.ndarray, lead: Lead) -> float | None:
        """Where on the go plan the ego's rear is ``return_gap_m`` ahead of the lead's
        front (the lead at constant speed); None: not within the plan."""
        lead_front = lead.s + lead.speed * tau + lead.length / 2
        ahead = s - self.ego_size[0] / 2 - lead_front
        done = np.flatnonzero(ahead >= self.config.return_gap_m)
        return float(s[done[0]]) if len(done) else None

    def step(
        self, t: float, ego: EgoState, lead: Lead | None, obstacles: list[Obstacle], target: float
    ) -> Pass | None:
        """The pass committed on this tick (None: none now, or already committed)."""
        c = self.config
        if self.committed is not None or lead is None or lead.s <= ego.s:
            return None
        if self.gap(ego, lead) > c.ready_gap_m or lead.speed > target - c.min_speed_gain:
            return None
        drawn = self.plan(ego, lead, target)
        if drawn is None:
            return None
        candidate, duration = drawn
        route = self.route_of((candidate.knots, candidate.offsets))
        span = duration + c.accept_margin_s
        lane = float(route.headings(np.array([ego.s]))[0])
        against = [ob for ob in obstacles if not self._with_ego(ob, t, lane)]
        waits = replace(self.planner_cfg, horizon_s=span, margin_m=c.accept_gap_m)
        clears = replace(self.planner_cfg, horizon_s=span)  # the lead, at the planner's margin
        for cfg, known in ((waits, against), (clears, [lead.obstacle(t, span)])):
            if Planner(route, cfg, self.ego_size).first_conflict(t, ego, known) is not None:
                return None
        self.committed = candidate
        return candidate
