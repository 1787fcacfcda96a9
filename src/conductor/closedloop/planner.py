"""The ego's planner: longitudinal control along its route from the world model it holds.

In the style of the authors' vehicle side (``shared/notes/authors_code.md``, "Vehicle
side"), every 50 ms tick:

1. **Go plan.** The ego's path if it keeps going: from its arc position and speed,
   accelerating at ``accel`` towards the target speed (50 km/h), sampled every
   ``step_s`` over ``horizon_s``.
2. **Time-synchronised proximity check** against every obstacle's top-``modes``
   trajectories (the edge's forecasts, and the ego's own detections held where they
   were seen): each trajectory is read at the *same absolute time* as the ego's
   sample, so a forecast made ``age`` seconds ago is indexed ``age`` seconds further
   in. Each footprint is three discs along its heading (the standard covering of a
   rectangle: centres at 0 and ±L/3, radius √((L/6)² + (W/2)²)); a conflict is the
   first sample where a disc of the ego's and one of the obstacle's come within
   ``margin_m``. Its time from now is the TTC, its distance along the path the
   conflict distance. (The authors check centres within 2 m, which lets a stopped
   crossing car overlap the ego's bonnet; footprints do not.) An obstacle now behind
   the ego's rear bumper that moves the ego's way (``follower_speed``) is not
   checked: the gap is the follower's to keep.
3. **Speed planning** (``yield_decels``): with a conflict between ``ttc_brake_s`` and
   the horizon, the gentlest constant deceleration whose plan meets no obstacle over
   the horizon: the ego lets a vehicle pass (a head-on car in the lane it overtakes
   through) instead of driving on and stopping for it at TTC < 2 s. Without such a
   plan it drives on.
4. **Brake** when TTC < ``ttc_brake_s``: the deceleration that stops ``buffer_m`` short
   of where the ego's footprint would first come within ``zone_margin_m`` of the
   obstacle's forecast path (the conflict *zone*, not the meeting point: an ego that
   slows meets the obstacle earlier in its path; and a forecast errs sideways), at
   least ``min_brake`` and at most ``rss_decel``.
5. **RSS-style emergency latch** (ρ = 0.1 s response, 6 m/s² braking, 1 m buffer): when
   the conflict lies within the RSS stopping distance v·ρ + v²/(2·6) + 1 m, brake at
   ``rss_decel`` and hold it for max(20 ticks, TTC / tick) ticks; the latch ends
   early when the ego is below 2 km/h or the threat's distance has grown for 3
   ticks.

The planner is a state machine over ticks (the latch); time, poses and obstacles are
passed in. Units: metres, seconds, m/s, m/s².
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from conductor.core.errors import ConfigError

PAST_S = 3.0  # how far back the planner keeps the ego's poses (a remembered, stale track)
ZONE_STEP_M = 0.25  # resolution of where the ego would enter an obstacle's path


@dataclass(frozen=True)
class PlannerConfig:
    target_speed: float = 50.0 / 3.6  # m/s
    accel: float = 1.5  # towards the target speed
    tick_s: float = 0.05
    step_s: float = 0.05  # sampling of the go plan and the trajectories
    horizon_s: float = 4.0
    modes: int = 2  # top modes of each forecast checked
    margin_m: float = 0.3  # footprints (three discs each) this close are a conflict
    ttc_brake_s: float = 2.0
    min_brake: float = 2.0  # the softest brake once TTC < ttc_brake_s
    buffer_m: float = 1.0  # RSS buffer; the brake stops this short of the conflict
    # The conflict zone is the obstacle's forecast path widened by this much: forecasts
    # err sideways (dev seed 0: a threat's forecast put its lane 2.5 m off where it
    # crossed, and stopping short of the forecast's path left the ego's bonnet in the
    # true one).
    zone_margin_m: float = 2.5
    rss_response_s: float = 0.1
    rss_decel: float = 6.0
    latch_min_ticks: int = 20
    latch_exit_speed: float = 2.0 / 3.6
    latch_exit_growing_ticks: int = 3
    # Vehicles facing a red (or yellow) light are expected to stop if they can at this
    # deceleration (m/s²; ``closedloop.right_of_way``); None: every forecast is checked
    # as it is (the authors' vehicle side).
    expect_stop_decel: float | None = 4.0
    # ...and one that no longer can is also checked going on at its speed (a second
    # mode, ``right_of_way.running_mode``), not only on forecasts that still stop it
    expect_red_runners: bool = False
    # Speed planning: with a conflict between ``ttc_brake_s`` and the horizon, the
    # gentlest of these constant decelerations (m/s²) whose plan meets no obstacle
    # over the horizon, so the ego lets it pass instead of stopping for it at
    # TTC < 2 s; () (the default) keeps the authors' brake-at-TTC-only rule.
    yield_decels: tuple[float, ...] = ()
    # Each world-model forecast is read at the absolute time of the ego's sample (the
    # authors' ``forecast_age.py``: re-indexed by its age at use). False: its first
    # point is read as the present, so the world model's age goes uncompensated (the
    # authors' vehicle side before that fix; ``authors-stale``).
    reindex_by_age: bool = True
    # Forecasts of vehicles on a lane are kept to their offset from its centre line
    # (``closedloop.lane_keeping``: where they go along it is the forecast's); False:
    # checked as forecast (the authors' vehicle side).
    keep_lanes: bool = True
    # An obstacle behind the ego's rear bumper (now, or where the ego was when the
    # obstacle was seen) and moving its way faster than this (m/s along the ego's
    # heading) is not checked: keeping the gap is the follower's (RSS's rear-end rule),
    # and braking for it only shortens that gap. None: checked (the authors' vehicle
    # side, which leaves out only what stays behind).
    follower_speed: float | None = 1.0
    # A world-model track whose confidence (``Tracks.scores``: its detections' scores as
    # its tracker smoothed them; the wire's existence probability) is below this is not
    # an obstacle (``closedloop.obstacles.from_world_model``); None: every track is (the
    # default before 2026-12-25, every closed-loop figure before then). Tracks with no
    # confidence (the Oracle's ground truth) are always obstacles, and so are the ego's
    # own detections. 0.4: above a phantom the fused map scored 0.20-0.30, below every
    # threat update of the dev runs (decisions/2026-12-25-track-confidence.md).
    min_track_score: float | None = 0.4

    def __post_init__(self) -> None:
        positive = ("target_speed", "accel", "tick_s", "step_s", "horizon_s")
        for name in positive + ("ttc_brake_s", "min_brake", "rss_decel"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"PlannerConfig.{name} must be positive")
        if self.min_brake > self.rss_decel:
            raise ConfigError("PlannerConfig.min_brake must not exceed rss_decel")
        if self.margin_m < 0 or self.zone_margin_m < 0:
            raise ConfigError("PlannerConfig.margin_m and zone_margin_m must be ≥ 0")
        if self.expect_stop_decel is not None and not self.expect_stop_decel > 0:
            raise ConfigError("PlannerConfig.expect_stop_decel must be positive or None")
        if any(not (0 < a <= self.rss_decel) for a in self.yield_decels):
            raise ConfigError("PlannerConfig.yield_decels must lie in (0, rss_decel]")
        if self.follower_speed is not None and self.follower_speed < 0:
            raise ConfigError("PlannerConfig.follower_speed must be ≥ 0 or None")
        score = self.min_track_score
        if score is not None and not (np.isfinite(score) and 0 <= score <= 1):
            raise ConfigError("PlannerConfig.min_track_score must be None or in [0, 1]")
        if self.modes < 1 or self.latch_min_ticks < 0 or self.latch_exit_growing_ticks < 1:
            raise ConfigError("PlannerConfig: modes ≥ 1, latch ticks ≥ 0, growing ticks ≥ 1")


# The planners a run may use: ``authors`` is the authors' vehicle side (every forecast
# checked as it is, brake at TTC < 2 s); ``signal-aware`` also expects vehicles facing
# a red light to stop while they still can (``closedloop.right_of_way``; the default
# until 2026-12-24, every closed-loop figure before then);
# ``anticipating`` adds speed planning: it slows early to let a conflicting vehicle
# pass rather than stopping for it late; ``authors-stale`` is the authors' vehicle side
# reading each forecast's first point as the present (no re-indexing by age), the
# planner whose position error the paper's 300 ms bound is derived from
# (``decisions/2026-12-21-stale-forecasts.md``).
# ``signal-aware-cv`` (the default since 2026-12-24) is ``signal-aware`` whose
# expectation has its mirror: a vehicle facing red that can no longer stop at 4 m/s² is
# also checked running the red at its speed (``PlannerConfig.expect_red_runners``;
# chosen on the dev seeds 0–9, decisions/2026-12-24-closed-loop-world.md).
# ``signal-aware-cv-stale`` is the default reading each forecast's first point as the
# present: the one mechanism the paper's 300 ms bound is derived from, without the
# authors' other differences (decisions/2026-12-25-stale-default-planner.md).
PLANNERS = (
    "signal-aware",
    "anticipating",
    "authors",
    "authors-stale",
    "signal-aware-cv",
    "signal-aware-cv-stale",
)
DEFAULT_PLANNER = "signal-aware-cv"
YIELD_DECELS = (0.5, 1.0, 1.5, 2.0)  # m/s², the anticipating planner's plans


def planner_config(name: str) -> PlannerConfig:
    """The configuration of one of :data:`PLANNERS`."""
    if name == "signal-aware":
        return PlannerConfig()
    if name == "signal-aware-cv":
        return PlannerConfig(expect_red_runners=True)
    if name == "signal-aware-cv-stale":
        return PlannerConfig(expect_red_runners=True, reindex_by_age=False)
    if name == "anticipating":
        return PlannerConfig(yield_decels=YIELD_DECELS)
    if name == "authors":
        return PlannerConfig(expect_stop_decel=None, keep_lanes=False, follower_speed=None)
    if name == "authors-stale":
        return PlannerConfig(
            expect_stop_decel=None, reindex_by_age=False, keep_lanes=False, follower_speed=None
        )
    raise ConfigError(f"unknown planner {name!r} (known: {', '.join(PLANNERS)})")


@dataclass(frozen=True)
class Route:
    """The ego's path: an (N, 2) polyline in the locale frame and its arc lengths."""

    polyline: np.ndarray
    arc: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        pts = np.asarray(self.polyline, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.isfinite(pts).all():
            raise ConfigError("Route.polyline must be a finite (N ≥ 2, 2) array")
        seg = np.hypot(*np.diff(pts, axis=0).T)
        object.__setattr__(self, "polyline", pts)
        object.__setattr__(self, "arc", np.concatenate([[0.0], np.cumsum(seg)]))

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def at(self, s: np.ndarray | float) -> np.ndarray:
        """(…, 2) points at arc positions ``s`` (clamped to the route)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        x = np.interp(s, self.arc, self.polyline[:, 0])
        y = np.interp(s, self.arc, self.polyline[:, 1])
        return np.stack([x, y], axis=-1)

    def headings(self, s: np.ndarray) -> np.ndarray:
        """Headings of the route at arc positions ``s`` (beyond its ends: its end's)."""
        s = np.asarray(s, dtype=np.float64)
        lo = np.clip(s - 0.5, 0.0, self.length - 1.0)
        d = self.at(lo + 1.0) - self.at(lo)
        return np.arctan2(d[..., 1], d[..., 0])


@dataclass(frozen=True)
class Obstacle:
    """Something the ego may hit: ``modes`` (M, T, 2) positions at ``t0 + k·dt``
    (k = 0 .. T−1, row 0 its position at ``t0``), best mode first; ``edge``: from the
    world model (else the ego's own detection); ``velocity``: its tracked (vx, vy) at
    ``t0`` where a tracker estimated one (row 0 and the forecast's first waypoint can
    come from different estimates: a reused forecast lags its track by up to the
    divergence gate's radius, so their difference is no speed)."""

    track_id: int
    t0: float
    dt: float
    modes: np.ndarray
    edge: bool = True
    size: tuple[float, float] = (4.6, 1.9)  # length, width
    yaw: float = 0.0  # heading where the trajectory does not move
    velocity: np.ndarray | None = None  # (2,) tracked velocity at t0, m/s

    def __post_init__(self) -> None:
        m = np.asarray(self.modes, dtype=np.float64)
        if m.ndim != 3 or m.shape[2] != 2 or m.shape[0] < 1 or m.shape[1] < 1:
            raise ConfigError("Obstacle.modes must be (M ≥ 1, T ≥ 1, 2)")
        if not np.isfinite(m).all() or not self.dt > 0:
            raise ConfigError("Obstacle: finite modes and a positive dt")
        object.__setattr__(self, "modes", m)
        if self.velocity is not None:
            v = np.asarray(self.velocity, dtype=np.float64)
            if v.shape != (2,) or not np.isfinite(v).all():
                raise ConfigError("Obstacle.velocity must be a finite (2,) vector")
            object.__setattr__(self, "velocity", v)

    def headings(self, positions: np.ndarray) -> np.ndarray:
        """(m, n) headings along (m, n, 2) sampled positions (``yaw`` where still)."""
        d = np.diff(positions, axis=1, append=positions[:, -1:] * 2 - positions[:, -2:-1])
        if positions.shape[1] < 2:
            return np.full(positions.shape[:2], self.yaw)
        moving = np.hypot(d[..., 0], d[..., 1]) > 1e-3
        return np.where(moving, np.arctan2(d[..., 1], d[..., 0]), self.yaw)

    def positions(self, times: np.ndarray, modes: int) -> np.ndarray:
        """(min(M, modes), len(times), 2) positions at absolute ``times`` (held at the
        first and last samples outside the trajectory)."""
        k = (np.asarray(times, dtype=np.float64) - self.t0) / self.dt
        grid = np.arange(self.modes.shape[1], dtype=np.float64)
        out = np.empty((min(modes, len(self.modes)), len(k), 2))
        for i, mode in enumerate(self.modes[: out.shape[0]]):
            out[i, :, 0] = np.interp(k, grid, mode[:, 0])
            out[i, :, 1] = np.interp(k, grid, mode[:, 1])
        return out


@dataclass(frozen=True)
class EgoState:
    s: float  # arc position on the route
    speed: float
    # what the road allows here (the lane's limit, the curve ahead); None: no cap
    speed_cap: float | None = None


@dataclass(frozen=True)
class Conflict:
    track_id: int
    ttc: float  # s from now
    # along the route from the ego's centre to where its footprint first touches the
    # obstacle's path (any time over the horizon): where braking must stop it short of
    distance: float
    edge: bool
    where: tuple[float, float]  # the obstacle's position at the conflict


@dataclass(frozen=True)
class Decision:
    accel: float  # the commanded longitudinal acceleration (negative: braking)
    brake: bool
    emergency: bool
    conflict: Conflict | None  # the earliest predicted conflict (braking or not)


class Planner:
    """One ego's planner; ``decide`` once per tick."""

    def __init__(
        self,
        route: Route,
        config: PlannerConfig = PlannerConfig(),
        ego_size: tuple[float, float] = (4.6, 1.9),
    ) -> None:
        self.route = route
        self.config = config
        self.ego_size = ego_size
        self._latch_ticks = 0
        self._latch_track: int | None = None
        self._latch_distances: list[float] = []
        # the ego's pose (t, x, y, heading) at each decision, for the follower rule
        self._past: deque[tuple[float, float, float, float]] = deque(
            maxlen=int(np.ceil(PAST_S / config.tick_s)) + 1
        )

    @property
    def latched(self) -> bool:
        return self._latch_ticks > 0

    def go_plan(self, ego: EgoState) -> tuple[np.ndarray, np.ndarray]:
        """Sample times from now (n,) and arc positions (n,) if the ego keeps going:
        its speed, rising at ``accel`` to its target speed (never falling)."""
        c = self.config
        target = self.target(ego)
        tau = np.arange(0.0, c.horizon_s + 1e-9, c.step_s)
        v0 = max(ego.speed, 0.0)
        ramp = np.minimum(tau, max(target - v0, 0.0) / c.accel)
        cruise = max(v0, target)
        s = ego.s + v0 * ramp + 0.5 * c.accel * ramp**2 + cruise * (tau - ramp)
        return tau, s

    def brake_plan(self, ego: EgoState, decel: float) -> tuple[np.ndarray, np.ndarray]:
        """Sample times from now (n,) and arc positions (n,) braking at ``decel`` from
        now until the ego stands (then standing)."""
        c = self.config
        tau = np.arange(0.0, c.horizon_s + 1e-9, c.step_s)
        v0 = max(ego.speed, 0.0)
        t = np.minimum(tau, v0 / decel)
        return tau, ego.s + v0 * t - 0.5 * decel * t**2

    def first_conflict(
        self,
        t_now: float,
        ego: EgoState,
        obstacles: list[Obstacle],
        plan: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> Conflict | None:
        """The earliest time-synchronised conflict of the go plan (or of ``plan``: sample
        times from now and arc positions) with any obstacle mode whose centre is then
        not behind the ego's rear bumper."""
        c = self.config
        tau, s = self.go_plan(ego) if plan is None else plan
        ego_xy, ego_heading = self.route.at(s), self.route.headings(s)
        ego_discs, ego_r = _discs(ego_xy[None], ego_heading[None], self.ego_size)  # (1, n, 3, 2)
        axis = np.stack([np.cos(ego_heading), np.sin(ego_heading)], axis=-1)  # (n, 2)
        best: Conflict | None = None
        for ob in obstacles:
            if self._follows(t_now, ego_xy[0], axis[0], ob):
                continue
            pos = ob.positions(t_now + tau, c.modes)  # (m, n, 2)
            discs, r = _discs(pos, ob.headings(pos), ob.size)
            gaps = np.linalg.norm(ego_discs[:, :, :, None] - discs[:, :, None], axis=-1)
            # what would meet the ego from behind its rear bumper is not the ego's to
            # avoid by braking (RSS puts it on the one behind)
            ahead = np.einsum("mnk,nk->mn", pos - ego_xy[None], axis) > -self.ego_size[0] / 2
            close = (gaps < ego_r + r + c.margin_m).any(axis=(2, 3)) & ahead  # (m, n)
            hit = close.any(axis=0)
            if not hit.any():
                continue
            j = int(np.argmax(hit))
            if best is None or tau[j] < best.ttc:
                mode = int(np.argmax(close[:, j]))
                where = (float(pos[mode, j, 0]), float(pos[mode, j, 1]))
                reach = ego_r + r + c.margin_m + c.zone_margin_m
                zone = self._zone_entry(ego.s, float(s[j]), discs[mode], reach)
                best = Conflict(ob.track_id, float(tau[j]), zone - ego.s, ob.edge, where)
        return best

    def _follows(self, t_now: float, xy: np.ndarray, axis: np.ndarray, ob: Obstacle) -> bool:
        """The obstacle's most likely mode moves the ego's way faster than
        ``follower_speed`` over the next half second, and it is behind the ego's rear
        bumper now, or was behind where the ego was at the obstacle's own time ``t0``.

        The second reading is the one that holds for a forecast older than a tick (a
        remembered track, a stale world model): its follower was behind when it was
        last seen, and extrapolated at constant speed it runs into an ego that braked
        since, which a follower keeping its gap would not (dev seed 1 of the overtake,
        late fusion: the ego's own ghost seen 3 m behind it, remembered for 0.6 s,
        caught up with the ego in its forecast and held it braking)."""
        if self.config.follower_speed is None:
            return False
        now, soon = ob.positions(np.array([t_now, t_now + 0.5]), 1)[0]
        if float((soon - now) @ axis) / 0.5 <= self.config.follower_speed:
            return False
        if float((now - xy) @ axis) < -self.ego_size[0] / 2:
            return True
        if ob.t0 >= t_now:  # seen now: the present reading above is the one
            return False
        then = self._pose_at(ob.t0)
        if then is None:
            return False
        seen = ob.positions(np.array([ob.t0]), 1)[0, 0]
        back = np.array([np.cos(then[2]), np.sin(then[2])])
        return float((seen - then[:2]) @ back) < -self.ego_size[0] / 2

    def _pose_at(self, t: float) -> np.ndarray | None:
        """The ego's (x, y, heading) at ``t`` from its decisions (None: before them)."""
        if not self._past or t < self._past[0][0] - 1e-9:
            return None
        past = np.array(self._past)
        heading = np.unwrap(past[:, 3])
        return np.array(
            [np.interp(t, past[:, 0], past[:, k]) for k in (1, 2)]
            + [float(np.interp(t, past[:, 0], heading))]
        )

    def _zone_entry(self, s0: float, s_hit: float, path_discs: np.ndarray, reach: float) -> float:
        """The first arc position in [s0, s_hit] where the ego's footprint comes within
        ``reach`` of any of an obstacle's (n, 3, 2) discs along its path."""
        grid = np.append(np.arange(s0, s_hit, ZONE_STEP_M), s_hit)
        discs, _ = _discs(self.route.at(grid), self.route.headings(grid), self.ego_size)
        flat = path_discs.reshape(-1, 2)
        gaps = np.linalg.norm(discs[:, :, None] - flat[None, None], axis=-1)  # (g, 3, n·3)
        inside = (gaps < reach).any(axis=(1, 2))
        return float(grid[int(np.argmax(inside))]) if inside.any() else s_hit

    def target(self, ego: EgoState) -> float:
        """The speed the ego aims for: the target speed, capped by what the road allows."""
        c = self.config
        return c.target_speed if ego.speed_cap is None else min(c.target_speed, ego.speed_cap)

    def rss_distance(self, speed: float) -> float:
        c = self.config
        v = max(speed, 0.0)
        return v * c.rss_response_s + v * v / (2.0 * c.rss_decel) + c.buffer_m

    def decide(self, t_now: float, ego: EgoState, obstacles: list[Obstacle]) -> Decision:
        c = self.config
        x, y = self.route.at(ego.s)
        self._past.append(
            (t_now, float(x), float(y), float(self.route.headings(np.array([ego.s]))[0]))
        )
        conflict = self.first_conflict(t_now, ego, obstacles)
        target = self.target(ego)
        if ego.speed < target:
            cruise = min(c.accel, (target - ego.speed) / c.tick_s)
        else:  # above what the road allows ahead: shed it
            cruise = -min(c.min_brake, (ego.speed - target) / c.tick_s)
        if self.latched:
            if self._latch_exit(t_now, ego, obstacles):
                self._latch_ticks = 0
            else:
                self._latch_ticks -= 1
                return Decision(-c.rss_decel, True, True, conflict)
        if conflict is not None and conflict.ttc >= c.ttc_brake_s:
            for decel in c.yield_decels:  # the gentlest plan that lets it pass
                if self.first_conflict(t_now, ego, obstacles, self.brake_plan(ego, decel)) is None:
                    return Decision(-decel, True, False, conflict)
        if conflict is None or conflict.ttc >= c.ttc_brake_s:
            return Decision(cruise, False, False, conflict)
        if conflict.distance <= self.rss_distance(ego.speed):
            self._latch_ticks = max(c.latch_min_ticks, int(np.ceil(conflict.ttc / c.tick_s)))
            self._latch_track = conflict.track_id
            self._latch_distances = [self._threat_distance(t_now, ego, obstacles)]
            return Decision(-c.rss_decel, True, True, conflict)
        room = max(conflict.distance - c.buffer_m, 0.1)
        need = ego.speed**2 / (2.0 * room)
        return Decision(-float(np.clip(need, c.min_brake, c.rss_decel)), True, False, conflict)

    def _threat_distance(self, t_now: float, ego: EgoState, obstacles: list[Obstacle]) -> float:
        """Ego centre to the latched threat's best-mode position now (inf: gone)."""
        for ob in obstacles:
            if ob.track_id == self._latch_track:
                where = ob.positions(np.array([t_now]), 1)[0, 0]
                return float(np.hypot(*(where - self.route.at(ego.s))))
        return float("inf")

    def _latch_exit(self, t_now: float, ego: EgoState, obstacles: list[Obstacle]) -> bool:
        """Below 2 km/h, or the threat's distance grew on each of the last 3 ticks (a
        threat gone from the world model leaves the latch to its TTL)."""
        c = self.config
        if ego.speed < c.latch_exit_speed:
            return True
        distance = self._threat_distance(t_now, ego, obstacles)
        if np.isfinite(distance):
            self._latch_distances.append(distance)
        recent = self._latch_distances[-(c.latch_exit_growing_ticks + 1) :]
        return len(recent) > c.latch_exit_growing_ticks and all(
            b > a for a, b in zip(recent, recent[1:], strict=False)
        )


def _discs(
    centres: np.ndarray, headings: np.ndarray, size: tuple[float, float]
) -> tuple[np.ndarray, float]:
    """(…, 3, 2) disc centres covering footprints of ``size`` at (…, 2) centres and
    (…) headings, and the discs' radius."""
    length, width = size
    offsets = np.array([-length / 3.0, 0.0, length / 3.0])
    axis = np.stack([np.cos(headings), np.sin(headings)], axis=-1)  # (…, 2)
    discs = centres[..., None, :] + offsets[:, None] * axis[..., None, :]
    return discs, float(np.hypot(length / 6.0, width / 2.0))
