"""One closed-loop run on one simulated clock.

The traffic steps at 20 Hz (Δt = 50 ms). Every 100 ms the method publishes a world
model of that instant; it reaches the ego ``delay`` later (for the Oracle a fixed Δ;
the edge methods will take their delay from the network and cost models). Every
50 ms the ego's planner reads the latest world model delivered by then and commands
the ego's acceleration; the scenario's threat keeps its speed, the rest of the
traffic follows the simulator's IDM. The run ends at the scenario's duration, at a
collision, or when the ego has left the junction.

Methods are :class:`WorldModelSource`: the Oracle (ground truth inside the RSU's
grid, constant-velocity forecasts) here; the feature-level edge (Static, Joint,
Algorithm 1) in :mod:`~conductor.closedloop.edge_source`; late fusion and ego-only
in :mod:`~conductor.closedloop.late_source`. The planner checks the union of the
delivered world model and the ego's own detections of its latest sweep
(:func:`~conductor.closedloop.obstacles.merge`), which the feature-level methods
compute anyway (the ego's forward pass for its uplink).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from conductor.closedloop.lane_keeping import LaneKeeping
from conductor.closedloop.obstacles import (
    ObstacleMemory,
    from_detections,
    from_world_model,
    is_self,
    merge,
    read_as_present,
)
from conductor.closedloop.overtake import Lead, Overtake
from conductor.closedloop.planner import EgoState, Obstacle, Planner, PlannerConfig, Route
from conductor.closedloop.right_of_way import SignalExpectation
from conductor.closedloop.scenarios import Placement, Scenario, movement_of
from conductor.core.contracts import Detections, Forecast, PredictionSource, Tracks, WorldModel
from conductor.core.errors import ConfigError
from conductor.core.geometry import bev_iou
from conductor.sim.simulator import LocaleSimulator
from conductor.sim.traffic import Vehicle

PUBLISH_S = 0.1
GRID_HALF_M = 51.2  # the edge's fusion grid around the RSU (the world model's extent)
FORECAST_DT = 0.1
FORECAST_STEPS = 40
FREE_RUN_S = 30.0  # how long the no-threat reference run may take to cross
CLEAR_AFTER_M = 25.0  # a run ends when the ego is this far past the crossing point
LEAD_MATCH_M = 1.0  # a track this far beyond the lead's ends (on its line) is the lead


class WorldModelSource(Protocol):
    """A method: the world model of the scene now, and when it reaches the ego."""

    @property
    def period_s(self) -> float:
        """How often it publishes, seconds."""
        ...

    def publish(
        self, sim: LocaleSimulator, t: float, ego_id: int
    ) -> tuple[WorldModel, float] | None:
        """The world model of now and when it reaches the ego (None: none reaches it)."""
        ...

    def own_detections(self) -> Detections | None:
        """The ego's own boxes from the sweep of the last publish (None: none)."""
        ...


@dataclass(frozen=True)
class OracleSource:
    """Ground truth inside the RSU's grid with constant-velocity forecasts, delivered
    ``delay_s`` after the instant it represents (the paper's Oracle delay sweep).
    ``seen_only``: only the objects at least one cooperating agent (the RSU, every CAV)
    has a line of sight to (the simulator's 9-line test): perfect perception of what
    the sensors cover, rather than of everything."""

    delay_s: float = 0.0
    seen_only: bool = False
    period_s: float = PUBLISH_S

    def __post_init__(self) -> None:
        if not 0.0 <= self.delay_s <= 5.0:
            raise ConfigError(f"oracle delay must be in [0, 5] s, got {self.delay_s}")

    def own_detections(self) -> Detections | None:
        return None  # the Oracle's world model is ground truth: nothing to add

    def publish(self, sim: LocaleSimulator, t: float, ego_id: int) -> tuple[WorldModel, float]:
        objects = sim.objects()
        inside = (np.abs(objects.boxes[:, 0]) < GRID_HALF_M) & (
            np.abs(objects.boxes[:, 1]) < GRID_HALF_M
        )
        if self.seen_only:
            inside &= seen_by_any_agent(sim, objects)
        return ground_truth_world_model(objects, inside, t), t + self.delay_s


def seen_by_any_agent(sim: LocaleSimulator, objects) -> np.ndarray:
    """(M,) objects with a clear line of sight from the RSU or any CAV's roof."""
    from conductor.sim.occlusion import line_of_sight_occluded

    blockers = np.concatenate([objects.boxes, sim.structures]).astype(np.float32)
    rows = np.arange(len(objects.ids))
    eyes: list[tuple[np.ndarray, int]] = [(sim.rsu_origin.copy(), -1)]
    cavs = np.flatnonzero(objects.is_cav)
    ground = sim.terrain.height(objects.boxes[cavs, :2])
    eyes += [
        (np.array([objects.boxes[r, 0], objects.boxes[r, 1], g + EGO_SENSOR_HEIGHT_M]), int(r))
        for r, g in zip(cavs, ground, strict=True)
    ]
    seen = np.zeros(len(rows), bool)
    for eye, own in eyes:
        keep = np.arange(len(blockers)) != own
        index = np.where(rows > own, rows - 1, rows) if own >= 0 else rows
        look = rows != own
        blocked = line_of_sight_occluded(eye, objects.boxes[look], blockers[keep], index[look])
        seen[look] |= ~blocked
    return seen


def ground_truth_world_model(objects, keep: np.ndarray, t: float) -> WorldModel:
    n = int(keep.sum())
    boxes = objects.boxes[keep].astype(np.float32)
    vel = objects.velocities[keep].astype(np.float32)
    steps = (np.arange(1, FORECAST_STEPS + 1) * FORECAST_DT)[None, :, None]
    trajs = boxes[:, None, :2] + steps * vel[:, None, :2]
    tracks = Tracks(
        ids=objects.ids[keep].astype(np.int64),
        boxes=boxes,
        velocities=vel,
        position_var=np.zeros(n, np.float32),
        ages=np.ones(n, np.int32),
        hits=np.ones(n, np.int32),
        last_observed=np.full(n, t),
    )
    forecast = Forecast(
        track_ids=tracks.ids,
        trajectories=trajs[:, None].astype(np.float32),
        probabilities=np.ones((n, 1), np.float32),
        source=np.full(n, int(PredictionSource.LINEAR), np.int8),
        t_origin=t,
        dt=FORECAST_DT,
    )
    return WorldModel(t, t, tracks, forecast, 0, np.zeros(1, np.int64))


@dataclass(frozen=True)
class Tick:
    """One planner tick of the per-tick log."""

    t: float
    ego_s: float
    ego_speed: float
    accel: float
    brake: bool
    emergency: bool
    conflict_track: int  # -1: none
    conflict_ttc: float  # inf: none
    aoi_ms: float  # age of the world model the planner used (nan: none yet)
    threat_known: bool  # the threat is in that world model
    gap_m: float  # ego centre to the threat's centre
    true_ttc: float  # time-synchronised TTC on ground truth at constant speeds (inf: none)


@dataclass
class RunResult:
    scenario: Scenario
    method: str
    ticks: list[Tick] = field(default_factory=list)
    collision: bool = False
    collided_with: int = -1
    ego_id: int = -1
    threat_id: int = -1
    false_brakes: int = 0
    # of those ticks, the ones whose braked-for track matches a pedestrian or cyclist
    # (``sim.walkers``: moving distractors, not ground-truth objects; the realistic world)
    distractor_brakes: int = 0
    reference_speed: float = float("nan")  # the ego's mean speed with no threat
    # with ``record``: what each tick looked like, for the animated BEV
    snapshots: list[Snapshot] = field(default_factory=list)
    structures: np.ndarray = field(default_factory=lambda: np.zeros((0, 7), np.float32))
    route: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


@dataclass(frozen=True)
class Snapshot:
    """One tick for the animation: the ground truth and what the planner used."""

    ids: np.ndarray  # (M,) object ids
    boxes: np.ndarray  # (M, 7)
    tracks: np.ndarray  # (T, 2) the world model's track positions (its represent time)
    forecasts: tuple[np.ndarray, ...]  # each obstacle's checked modes, (m, n, 2)


def _place(sim: LocaleSimulator, p: Placement, control: str, **kw) -> Vehicle:
    m = movement_of(sim.locale, p.arm, p.turn, p.lane)
    s = sim.traffic.stop_line(m) - p.s_to_stop - p.size[0] / 2
    return sim.traffic.add_vehicle(m, s, p.speed, p.size, _cls(p), p.is_cav, control, **kw)


def _place_ego(sim: LocaleSimulator, scenario: Scenario, **kw) -> tuple[Vehicle, Route]:
    """The ego (commanded) and its route: its movement's centre line (an overtake moves
    it sideways once the ego commits to its pass)."""
    ego = _place(sim, scenario.ego, "commanded", **kw)
    return ego, Route(sim.traffic.path_points(ego.movement))


def _place_actors(sim: LocaleSimulator, scenario: Scenario) -> Vehicle | None:
    """The scenario's queued CAVs, scripted vehicles and lead; returns the lead."""
    for q in scenario.queued:
        _place(sim, q, "idm")
    for o in scenario.occluders:
        _place(sim, o, "scripted")
    return None if scenario.lead is None else _place(sim, scenario.lead, "scripted")


def _lead_state(sim: LocaleSimulator, lead: Vehicle | None) -> Lead | None:
    """The lead as the ego's radar gives it (None: none, or it has left the map)."""
    if lead is None or lead not in sim.traffic.vehicles:
        return None
    x, y, yaw = sim.traffic.path(lead.movement).pose(lead.s)
    return Lead(lead.s, lead.v, lead.length, lead.width, (float(x), float(y)), float(yaw))


class _Manoeuvre:
    """The ego's overtake of the scenario's lead, if it has one: the lead as an
    obstacle, the pass once committed (the ego's lateral offset and route), and the
    following acceleration; without a lead every method is the identity."""

    def __init__(self, sim, ego, lead, planner: Planner, threat_m: int) -> None:
        self.sim, self.ego, self.lead, self.planner = sim, ego, lead, planner
        self.threat_m = threat_m
        self.overtake = None
        if lead is not None:
            self.overtake = Overtake(
                lambda lateral: Route(sim.traffic.path_points(ego.movement, lateral)),
                planner.config,
                planner.ego_size,
            )
        self.state: Lead | None = None
        # where the ego's route meets the threat's path (ego's arc, threat's arc), and
        # where a run ends; an overtake knows them once it commits
        self.meet: tuple[float, float] | None = None
        self.end_s = float("inf")
        if self.overtake is None:
            self.meet = _conflict_s(sim, planner.route, threat_m)
            self.end_s = self.meet[0] + CLEAR_AFTER_M

    def obstacles(self, t: float, obstacles: list[Obstacle]) -> list[Obstacle]:
        """``obstacles`` with the lead as the radar gives it; the radar wins over any
        track or detection whose centre lies on the lead's footprint (as the edge wins
        over the ego's own detections), so the lead's forecast is its measured speed."""
        self.state = _lead_state(self.sim, self.lead)
        if self.state is None:
            return obstacles
        st = self.state
        axis = np.array([np.cos(st.yaw), np.sin(st.yaw)])
        kept = []
        for ob in obstacles:
            rel = ob.positions(np.array([t]), 1)[0, 0] - np.asarray(st.xy)
            along, side = float(rel @ axis), float(rel[1] * axis[0] - rel[0] * axis[1])
            if abs(along) > st.length / 2 + LEAD_MATCH_M or abs(side) > st.width / 2:
                kept.append(ob)
        return [*kept, st.obstacle(t, self.planner.config.horizon_s)]

    def commit(self, t: float, ego: EgoState, obstacles: list[Obstacle]) -> bool:
        """Commit to the pass if the oncoming lane is clear now, or move a committed
        pass's return later if the ego fell behind it (True: the route changed)."""
        if self.overtake is None:
            return False
        target = self.planner.target(ego)
        first = self.overtake.committed is None
        if first:
            done = self.overtake.step(t, ego, self.state, obstacles, target)
        else:
            done = self.overtake.extend(ego, self.state, target)
        if done is None:
            return False
        self.ego.lateral = (done.knots, done.offsets)
        self.planner.route = self.overtake.route_of(self.ego.lateral)
        if first:
            self.meet = _conflict_s(self.sim, self.planner.route, self.threat_m, head_on=True)
        assert self.meet is not None
        self.end_s = max(self.meet[0] + CLEAR_AFTER_M, done.end_s)
        return True

    def accel(self, decision_accel: float, ego: EgoState) -> float:
        if self.overtake is None or self.state is None:
            return decision_accel
        follow = self.overtake.follow_accel(ego, self.state, self.planner.target(ego))
        return min(decision_accel, follow)


def _cls(p: Placement):
    from conductor.core.contracts import ObjectClass

    return ObjectClass.TRUCK if p.size[0] > 7.0 else ObjectClass.CAR


def _conflict_s(
    sim: LocaleSimulator, route: Route, threat_m: int, head_on: bool = False
) -> tuple[float, float]:
    """Arc positions (ego's route, threat) of the first place where the ego's route
    meets the threat's centre line: where it crosses it, or with ``head_on`` the middle
    of the stretch it then drives along it (an overtake's pass through the oncoming
    lane: the car, timed to that point, meets the free-driving ego head-on mid-pass)."""
    ra, rb = route, Route(sim.traffic.path_points(threat_m))
    sa = np.linspace(0.0, ra.length, int(ra.length * 10))
    sb = np.linspace(0.0, rb.length, int(rb.length * 10))
    pa, pb = ra.at(sa), rb.at(sb)
    d = np.hypot(pa[:, None, 0] - pb[None, :, 0], pa[:, None, 1] - pb[None, :, 1])
    gap = d.min(axis=1)
    near = gap <= 1.0
    if not near.any():
        raise ConfigError("the ego's and the threat's paths do not cross")
    first = int(np.argmax(near))  # where the ego's route first meets the threat's path
    run = first + int(np.argmin(near[first:])) if not near[first:].all() else len(near)
    if head_on:
        i = (first + run - 1) // 2
    else:  # the closest point of that meeting
        i = first + int(np.argmin(gap[first:run]))
    return float(sa[i]), float(sb[int(np.argmin(d[i]))])


def _free_arrival(
    scenario: Scenario, planner_cfg: PlannerConfig, threat_m: int
) -> tuple[float, float, tuple[float, float]]:
    """The ego driving alone (its lead, if any, the only other vehicle it knows):
    (the time it reaches where its route meets the threat's path, its mean speed until
    the run would end, and that meeting point: ego's arc, threat's arc)."""
    sim = LocaleSimulator(scenario.sim, scenario.seed)
    ego, route = _place_ego(sim, scenario, v_desired=planner_cfg.target_speed)
    lead = None if scenario.lead is None else _place(sim, scenario.lead, "scripted")
    planner = Planner(route, planner_cfg, (scenario.ego.size[0], scenario.ego.size[1]))
    drive = _Manoeuvre(sim, ego, lead, planner, threat_m)
    trace: list[tuple[float, float]] = []
    speeds: list[float] = []
    while sim.traffic.t < max(scenario.duration_s, FREE_RUN_S) and ego in sim.traffic.vehicles:
        if ego.s > drive.end_s:
            break
        t = sim.traffic.t
        state = EgoState(ego.s, ego.v, sim.traffic.speed_cap(ego))
        obstacles = drive.obstacles(t, [])
        drive.commit(t, state, obstacles)
        ego.command = drive.accel(planner.decide(t, state, obstacles).accel, state)
        speeds.append(ego.v)
        trace.append((t, ego.s))
        sim.traffic.step()
    if drive.meet is None:
        raise ConfigError("the ego never starts its overtake within the run")
    times, arcs = np.array(trace).T
    reached = np.flatnonzero(arcs >= drive.meet[0])
    if not len(reached):
        raise ConfigError("the ego never reaches the conflict point within the run")
    return float(times[reached[0]]), float(np.mean(speeds)), drive.meet


def run(
    scenario: Scenario,
    source: WorldModelSource,
    method: str,
    planner_cfg: PlannerConfig | None = None,
    record: bool = False,
    own_view: bool = True,
) -> RunResult:
    """One closed-loop run of ``scenario`` with the world models of ``source``
    (``record``: keep a snapshot per tick for the animation; ``own_view``: the
    planner adds the ego's own detections to the world model's tracks)."""
    planner_cfg = planner_cfg or PlannerConfig()
    sim = LocaleSimulator(scenario.sim, scenario.seed)
    threat_m = movement_of(
        sim.locale, scenario.threat.arm, scenario.threat.turn, scenario.threat.lane
    )
    ego, route = _place_ego(sim, scenario, v_desired=planner_cfg.target_speed)
    t_ego, v_ref, (_, s_threat_c) = _free_arrival(scenario, planner_cfg, threat_m)
    lead = _place_actors(sim, scenario)
    t_meet = t_ego + scenario.threat_offset_s
    s0 = s_threat_c - scenario.threat.speed * t_meet
    threat: Vehicle | None = None
    threat_spawn_t = 0.0 if s0 >= 0.0 else -s0 / scenario.threat.speed

    planner = Planner(route, planner_cfg, (scenario.ego.size[0], scenario.ego.size[1]))
    drive = _Manoeuvre(sim, ego, lead, planner, threat_m)
    lanes = LaneKeeping(sim.locale) if planner_cfg.keep_lanes else None
    rules = None
    if planner_cfg.expect_stop_decel is not None:
        rules = SignalExpectation(
            sim.locale,
            sim.traffic.signals,
            planner_cfg.expect_stop_decel,
            planner_cfg.expect_red_runners,
        )
    result = RunResult(scenario, method, ego_id=ego.id, reference_speed=v_ref)
    if record:
        result.structures = sim.structures.copy()
        result.route = route.polyline.copy()
    pending: deque[tuple[float, WorldModel]] = deque()
    held: WorldModel | None = None
    memory = ObstacleMemory()
    own: Detections | None = None  # the ego's own boxes, usable from the next tick
    own_next: Detections | None = None
    trace: dict[int, np.ndarray] = {}  # the ego's pose (x, y, yaw) per tick index
    next_publish = 0.0
    ticks = int(round(scenario.duration_s / planner_cfg.tick_s))
    for _ in range(ticks):
        t = sim.traffic.t
        if threat is None and t >= threat_spawn_t - 1e-9:
            threat = sim.traffic.add_vehicle(
                threat_m, max(s0, 0.0), scenario.threat.speed, scenario.threat.size,
                _cls(scenario.threat), False, "scripted",
            )  # fmt: skip
            result.threat_id = threat.id
        trace[int(round(t / planner_cfg.tick_s))] = _pose(planner.route, ego.s)
        own, own_next = own_next if own_next is not None else own, None
        if t >= next_publish - 1e-9:
            out = source.publish(sim, t, ego.id)
            if out is not None:
                pending.append((out[1], out[0]))  # (delivered at, world model)
            own_next = source.own_detections() if own_view else None
            next_publish += source.period_s
        for arrival, wm in sorted(pending, key=lambda p: p[0]):
            if arrival <= t + 1e-9 and (held is None or wm.t_represent > held.t_represent):
                held = wm
        pending = deque(p for p in pending if p[0] > t + 1e-9)
        obstacles = []
        if held is not None:
            here = trace.get(int(round(held.t_represent / planner_cfg.tick_s)))
            obstacles = from_world_model(
                held, {ego.id}, here, _footprint(scenario), planner_cfg.min_track_score
            )
        obstacles = memory.recall(obstacles, t)
        # the false-brake test matches what was braked for at its true time
        as_published = {ob.track_id: ob for ob in obstacles}
        if not planner_cfg.reindex_by_age:
            obstacles = read_as_present(obstacles, t)
        if own is not None:
            mine = _not_ego(from_detections(own), trace, _footprint(scenario), planner_cfg)
            obstacles = merge(obstacles, mine, t)
        if lanes is not None:
            obstacles = lanes.apply(obstacles, planner_cfg.modes)
        if rules is not None:
            obstacles = rules.apply(obstacles, t)
        obstacles = drive.obstacles(t, obstacles)
        state = EgoState(ego.s, ego.v, sim.traffic.speed_cap(ego))
        if drive.commit(t, state, obstacles) and record:
            result.route = planner.route.polyline.copy()
        decision = planner.decide(t, state, obstacles)
        decision = replace(decision, accel=drive.accel(decision.accel, state))
        ego.command = decision.accel
        objects = sim.objects()
        result.ticks.append(
            _tick(t, ego, threat, decision, held, objects, planner.route, planner, sim.traffic)
        )
        if record:
            tau = np.arange(0.0, planner_cfg.horizon_s + 1e-9, 0.5)
            result.snapshots.append(
                Snapshot(
                    objects.ids.copy(),
                    objects.boxes.copy(),
                    np.zeros((0, 2)) if held is None else held.tracks.boxes[:, :2].copy(),
                    tuple(ob.positions(t + tau, planner_cfg.modes) for ob in obstacles),
                )
            )
        c = decision.conflict
        if decision.brake and c is not None:
            braked_for = as_published.get(c.track_id) or next(
                ob for ob in obstacles if ob.track_id == c.track_id
            )
            walkers = (sim.walkers.boxes(t), sim.walkers.velocities(t)[:, :2])
            false, distractor = judge_brake(braked_for, c.where, t, objects, ego.id, walkers)
            result.false_brakes += false
            result.distractor_brakes += distractor
        hit = _collision(objects, ego.id)
        if hit >= 0:
            result.collision, result.collided_with = True, hit
            break
        if ego not in sim.traffic.vehicles or ego.s > drive.end_s:
            break
        sim.traffic.step()
    return result


def _pose(route: Route, s: float) -> np.ndarray:
    """(x, y, yaw) on ``route`` at arc position ``s``."""
    xy = route.at(s)
    return np.array([xy[0], xy[1], float(route.headings(np.array([s]))[0])])


def _footprint(scenario: Scenario) -> tuple[float, float]:
    return (scenario.ego.size[0], scenario.ego.size[1])


def _not_ego(
    local: list[Obstacle], trace, size: tuple[float, float], cfg: PlannerConfig
) -> list[Obstacle]:
    """The ego's own boxes less any of itself (a detector can see its own roof)."""
    out = []
    for ob in local:
        here = trace.get(int(round(ob.t0 / cfg.tick_s)), None)
        xy = ob.positions(np.array([ob.t0]), 1)[0, 0]
        box = np.array([xy[0], xy[1], 0.0, ob.size[0], ob.size[1], 1.5, ob.yaw])
        if here is None or not is_self(box, here, size)[0]:
            out.append(ob)
    return out


def staged(scenario: Scenario, before_stop: float) -> tuple[LocaleSimulator, Vehicle, Vehicle]:
    """The scenario's world at its start, with the threat ``before_stop`` metres before
    its stop line: (simulator, ego, threat)."""
    sim = LocaleSimulator(scenario.sim, scenario.seed)
    ego, _ = _place_ego(sim, scenario)
    _place_actors(sim, scenario)
    threat = _place(sim, replace(scenario.threat, s_to_stop=before_stop), "scripted")
    return sim, ego, threat


def threat_sight_lines(scenario: Scenario, before_stop: float) -> tuple[bool, bool]:
    """(RSU's, ego's) line of sight to the threat blocked (the simulator's 9-line test,
    half blocked or more), with the threat ``before_stop`` metres before its stop line
    and the ego, queued CAVs and stopped vehicles where the scenario starts them."""
    from conductor.sim.occlusion import line_of_sight_occluded

    sim, ego, threat = staged(scenario, before_stop)
    objects = sim.objects()
    blockers = np.concatenate([objects.boxes, sim.structures]).astype(np.float32)
    row = int(np.flatnonzero(objects.ids == threat.id)[0])
    target = objects.boxes[row : row + 1]
    rsu = line_of_sight_occluded(sim.rsu_origin, target, blockers, np.array([row]))[0]
    e = int(np.flatnonzero(objects.ids == ego.id)[0])
    keep = np.arange(len(blockers)) != e  # the ego's sensor sits on its own roof
    ground = float(sim.terrain.height(objects.boxes[e : e + 1, :2])[0])
    eye = np.array([objects.boxes[e, 0], objects.boxes[e, 1], ground + EGO_SENSOR_HEIGHT_M])
    own = np.array([row - (row > e)])
    ego_blocked = line_of_sight_occluded(eye, target, blockers[keep], own)[0]
    return bool(rsu), bool(ego_blocked)


EGO_SENSOR_HEIGHT_M = 1.9


def _tick(t, ego, threat, decision, held, objects, route, planner, traffic) -> Tick:
    c = decision.conflict
    known = held is not None and threat is not None and _holds(held, threat, t, traffic)
    gap, true_ttc = np.inf, np.inf
    if threat is not None:
        row = np.flatnonzero(objects.ids == threat.id)
        if len(row):
            xy = objects.boxes[row[0], :2].astype(float)
            gap = float(np.hypot(*(xy - route.at(ego.s))))
            true_ttc = _true_ttc(t, ego, objects, row[0], planner)
    return Tick(
        t=float(t),
        ego_s=float(ego.s),
        ego_speed=float(ego.v),
        accel=float(decision.accel),
        brake=decision.brake,
        emergency=decision.emergency,
        conflict_track=-1 if c is None else c.track_id,
        conflict_ttc=np.inf if c is None else c.ttc,
        aoi_ms=np.nan if held is None else 1e3 * (t - held.t_represent),
        threat_known=known,
        gap_m=gap,
        true_ttc=true_ttc,
    )


def _holds(held: WorldModel, threat: Vehicle, t: float, traffic) -> bool:
    """The world model has a track of the threat: its ground-truth id (the Oracle's), or
    one within ``MATCH_RADIUS_M`` of where the threat was at the represent time (an
    edge's tracker numbers its own tracks; the threat keeps its speed, so where it
    was is exact)."""
    if (held.tracks.ids == threat.id).any():
        return True
    if not len(held.tracks.ids):
        return False
    back = threat.v * (t - held.t_represent)
    x, y, _ = traffic.path(threat.movement).pose(threat.s - back)
    d = np.hypot(held.tracks.boxes[:, 0] - x, held.tracks.boxes[:, 1] - y)
    return bool(d.min() < MATCH_RADIUS_M)


def _true_ttc(t, ego, objects, row, planner: Planner) -> float:
    """When ego (at its current speed along its route) and threat (at its velocity)
    first come within the planner's footprint margin, on ground truth; inf if never."""
    c = planner.config
    tau = np.arange(0.0, c.horizon_s + 1e-9, c.step_s)
    box = objects.boxes[row].astype(float)
    path = box[:2] + tau[:, None] * objects.velocities[row, :2]
    truth = Obstacle(-1, t, c.step_s, path[None], True, (box[3], box[4]), box[6])
    hit = planner.first_conflict(t, EgoState(ego.s, ego.v), [truth], (tau, ego.s + ego.v * tau))
    return float("inf") if hit is None else hit.ttc


def _collision(objects, ego_id: int) -> int:
    """The id of an object whose footprint overlaps the ego's (-1: none)."""
    row = np.flatnonzero(objects.ids == ego_id)
    if not len(row):
        return -1
    others = np.flatnonzero(objects.ids != ego_id)
    if not len(others):
        return -1
    iou = bev_iou(objects.boxes[row], objects.boxes[others])[0]
    hit = np.flatnonzero(iou > 0.0)
    return int(objects.ids[others[hit[0]]]) if len(hit) else -1


MATCH_RADIUS_M = 2.0


def judge_brake(
    braked_for: Obstacle, where, t: float, objects, ego_id: int, walkers
) -> tuple[bool, bool]:
    """(false, on a distractor) for a brake at ``t`` on ``braked_for`` with its conflict
    at ``where``: false when no ground-truth object but the ego matches it
    (``_has_counterpart``); on a distractor when it is false and one of ``walkers``
    ((W, 7) boxes, (W, 2) velocities: pedestrians and cyclists) matches it instead."""
    others = objects.ids != ego_id
    truth = (objects.boxes[others], objects.velocities[others, :2])
    if _has_counterpart(braked_for, where, t, *truth):
        return False, False
    return True, _has_counterpart(braked_for, where, t, *walkers)


def _has_counterpart(
    obstacle: Obstacle, where, t: float, boxes: np.ndarray, velocities: np.ndarray
) -> bool:
    """A braked-for obstacle is real when an object of ``boxes`` (M, 7) moving at
    ``velocities`` (M, 2) at ``t`` matches it: the obstacle where it was at its own
    time, or where it is now, lies within the match radius of that object's footprint
    (taken back along its velocity to the obstacle's time); or the conflict point lies
    within the match radius of the object's footprint at some instant of its
    constant-velocity path over the TTC window (a real object the world model placed
    late or early)."""
    if not len(boxes):
        return False
    boxes = np.asarray(boxes, float)
    vel = np.asarray(velocities, float)
    times = np.array([min(obstacle.t0, t), t])
    seen = obstacle.positions(times, 1)[0]  # (2, 2): at its own time, now
    for k in range(2):
        if (_footprint_distance(seen[k], boxes, vel * (times[k] - t)) < MATCH_RADIUS_M).any():
            return True
    for tau in np.arange(0.0, 2.0 + 1e-9, 0.05):
        if (_footprint_distance(np.asarray(where, float), boxes, vel * tau) < MATCH_RADIUS_M).any():
            return True
    return False


def _footprint_distance(point: np.ndarray, boxes: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """(M,) distance from ``point`` to each box's footprint moved by ``shift`` (M, 2)."""
    d = point - (boxes[:, :2] + shift)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    lon = np.abs(d[:, 0] * c + d[:, 1] * s) - boxes[:, 3] / 2
    lat = np.abs(-d[:, 0] * s + d[:, 1] * c) - boxes[:, 4] / 2
    return np.hypot(np.maximum(lon, 0.0), np.maximum(lat, 0.0))
