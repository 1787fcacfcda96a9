from dataclasses import replace

import numpy as np
import pytest

from conductor.closedloop.planner import EgoState, Obstacle, Planner, PlannerConfig, Route
from conductor.core.errors import ConfigError

STRAIGHT = Route(np.array([[0.0, 0.0], [200.0, 0.0]]))
CONSTANT = PlannerConfig(target_speed=10.0)  # the ego at 10 m/s keeps 10 m/s


def crossing(t0: float, t_cross: float, x: float = 15.0, speed: float = 8.0) -> Obstacle:
    """A vehicle driving north along x = ``x`` that crosses y = 0 at ``t_cross``."""
    t = np.arange(0.0, 8.0, 0.1)
    y = speed * (t + t0 - t_cross)
    return Obstacle(7, t0, 0.1, np.stack([np.full_like(t, x), y], axis=1)[None])


def held(x: float, y: float = 0.0, track_id: int = 3) -> Obstacle:
    return Obstacle(track_id, 0.0, 0.1, np.array([[[x, y]]]))


def test_an_empty_road_accelerates_to_the_target_speed_and_holds_it():
    planner = Planner(STRAIGHT, PlannerConfig())
    slow = planner.decide(0.0, EgoState(0.0, 5.0), [])
    assert slow.accel > 0 and not slow.brake and slow.conflict is None
    at_target = planner.decide(0.0, EgoState(0.0, 50 / 3.6), [])
    assert at_target.accel == 0.0


def test_the_check_is_time_synchronised():
    """The ego reaches x = 15 m in 1.5 s. A vehicle crossing there at that moment is a
    conflict; the same path crossed 3 s earlier or later is not, though it lies on
    the ego's path."""
    planner = Planner(STRAIGHT, CONSTANT)
    ego = EgoState(0.0, 10.0)
    now = planner.decide(0.0, ego, [crossing(0.0, 1.5)])
    assert now.brake and now.conflict.track_id == 7
    assert 1.0 < now.conflict.ttc < 1.5
    for t_cross in (-1.5, 4.5):
        assert not Planner(STRAIGHT, CONSTANT).decide(0.0, ego, [crossing(0.0, t_cross)]).brake


def test_an_old_forecast_is_read_as_far_ahead_as_it_is_old():
    """The same trajectory published 1 s ago: its crossing is 1 s earlier in the ego's
    time, when the ego is still 10 m short of it — no conflict; a forecast that is 1 s
    old and crosses 1 s later than the fresh one conflicts again."""
    ego = EgoState(0.0, 10.0)
    stale = crossing(t0=-1.0, t_cross=0.5)
    assert not Planner(STRAIGHT, CONSTANT).decide(0.0, ego, [stale]).brake
    shifted = crossing(t0=-1.0, t_cross=1.5)
    assert Planner(STRAIGHT, CONSTANT).decide(0.0, ego, [shifted]).brake


def test_a_far_conflict_brakes_gently_and_a_near_one_latches_the_emergency_brake():
    cfg = PlannerConfig(target_speed=15.0)
    far = Planner(STRAIGHT, cfg).decide(0.0, EgoState(0.0, 15.0), [held(31.0)])
    assert far.brake and not far.emergency
    # stop 1 m short of the conflict zone (the obstacle's footprint widened by the
    # zone margin)
    reach = 2 * np.hypot(4.6 / 6, 1.9 / 2) + cfg.margin_m + cfg.zone_margin_m
    assert far.conflict.distance == pytest.approx(31.0 - 4.6 / 3 - reach - 4.6 / 3, abs=0.3)
    assert -far.accel == pytest.approx(15.0**2 / (2 * (far.conflict.distance - 1.0)))
    assert far.conflict.ttc < 2.0

    planner = Planner(STRAIGHT, cfg)
    rss = planner.rss_distance(15.0)
    assert rss == pytest.approx(15.0 * 0.1 + 15.0**2 / 12.0 + 1.0)
    near = planner.decide(0.0, EgoState(0.0, 15.0), [held(rss)])
    assert near.emergency and near.accel == -6.0 and planner.latched
    # the threat vanishes from the world model: the latch holds (its TTL) ...
    for tick in range(1, 5):
        assert planner.decide(0.05 * tick, EgoState(0.0, 14.0), []).emergency
    # ... until the ego is below 2 km/h
    assert not planner.decide(0.3, EgoState(0.0, 0.4), []).emergency
    assert not planner.latched


def test_the_latch_ends_when_the_threat_moves_away_for_three_ticks():
    planner = Planner(STRAIGHT, PlannerConfig(target_speed=15.0))
    planner.decide(0.0, EgoState(0.0, 12.0), [held(9.0, track_id=5)])
    assert planner.latched
    decisions = [
        planner.decide(0.05 * k, EgoState(0.0, 11.0), [held(9.0 + 3.0 * k, 2.5 * k, track_id=5)])
        for k in range(1, 5)
    ]
    assert [d.emergency for d in decisions[:2]] == [True, True]
    assert not planner.latched


def test_a_stopped_ego_waits_while_the_go_plan_conflicts():
    """Standing before a crossing vehicle: going would meet it, so it keeps braking
    (the softest brake, nothing to shed); once it is past, it goes."""
    planner = Planner(STRAIGHT, PlannerConfig())
    waiting = planner.decide(0.0, EgoState(0.0, 0.0), [crossing(0.0, 1.6, x=2.5)])
    assert waiting.brake and waiting.accel < 0
    gone = Planner(STRAIGHT, PlannerConfig()).decide(
        0.0, EgoState(0.0, 0.0), [crossing(0.0, -2.0, x=2.5)]
    )
    assert not gone.brake and gone.accel > 0


def test_only_the_top_modes_are_checked():
    straight_on = np.stack([np.full(40, 15.0), np.linspace(30.0, 40.0, 40)], axis=1)
    crossing_mode = crossing(0.0, 1.5).modes[0, :40]
    ob = Obstacle(1, 0.0, 0.1, np.stack([straight_on, straight_on, crossing_mode]))
    assert not Planner(STRAIGHT, CONSTANT).decide(0.0, EgoState(0.0, 10.0), [ob]).brake
    three = PlannerConfig(target_speed=10.0, modes=3)
    assert Planner(STRAIGHT, three).decide(0.0, EgoState(0.0, 10.0), [ob]).brake


@pytest.mark.parametrize(
    "bad",
    [
        dict(ttc_brake_s=0.0), dict(min_brake=7.0), dict(modes=0), dict(step_s=-1.0),
        dict(min_track_score=1.5), dict(min_track_score=float("nan")),
    ],
)  # fmt: skip
def test_bad_planner_configs_are_config_errors(bad):
    with pytest.raises(ConfigError):
        PlannerConfig(**bad)


def test_bad_routes_and_obstacles_are_config_errors():
    with pytest.raises(ConfigError):
        Route(np.array([[0.0, 0.0]]))
    with pytest.raises(ConfigError):
        Route(np.array([[0.0, 0.0], [np.nan, 1.0]]))
    with pytest.raises(ConfigError):
        Obstacle(1, 0.0, 0.1, np.zeros((2, 3)))
    with pytest.raises(ConfigError):
        Obstacle(1, 0.0, 0.0, np.zeros((1, 3, 2)))


def test_what_would_meet_the_ego_from_behind_is_not_braked_for():
    """An obstacle overtaking from behind onto the ego's footprint, or one held just
    behind its rear bumper (e.g. a lagging track of the ego itself): braking cannot
    avoid it and is not the ego's duty (RSS), so neither is a conflict; the same
    obstacles ahead are."""
    ego = EgoState(50.0, 5.0)
    t = np.arange(0.0, 5.0, 0.1)
    gaining = Obstacle(9, 0.0, 0.1, np.stack([44.0 + 8.0 * t, np.zeros_like(t)], axis=1)[None])
    lagging = held(46.9, track_id=4)  # centre 3.1 m behind the ego's, rear bumper at 47.7
    planner = Planner(STRAIGHT, CONSTANT)
    assert planner.first_conflict(0.0, ego, [gaining]) is None
    assert planner.first_conflict(0.0, ego, [lagging]) is None
    ahead = planner.first_conflict(0.0, ego, [held(60.0)])
    assert ahead is not None and ahead.distance > 0


def test_a_follower_whose_forecast_runs_into_the_ego_is_the_followers_to_avoid():
    """A track 4 m behind the ego whose forecast is faster than the ego (its own lagging
    ghost, or a car closing up behind): braking only shortens the gap, so with the
    follower rule it is not a conflict, without it, it is."""
    ego = EgoState(50.0, 5.0)
    t = np.arange(0.0, 5.0, 0.1)
    closing = Obstacle(9, 0.0, 0.1, np.stack([46.0 + 12.0 * t, np.zeros_like(t)], axis=1)[None])
    assert Planner(STRAIGHT, CONSTANT).first_conflict(0.0, ego, [closing]) is None
    unruled = Planner(STRAIGHT, replace(CONSTANT, follower_speed=None))
    assert unruled.first_conflict(0.0, ego, [closing]) is not None


def test_a_follower_seen_behind_the_ego_stays_the_followers_once_the_ego_braked():
    """A track seen 3.5 m behind the ego (1.2 m past its rear bumper) at 10 m/s, read
    0.6 s later, after the ego slowed: extrapolated, it is now alongside the ego's rear
    and runs into it. Where the ego was when the track was seen makes it a follower; a
    planner that never saw the ego there, or without the rule, brakes for it."""
    t = np.arange(0.0, 5.0, 0.1)
    ghost = Obstacle(9, 0.0, 0.1, np.stack([46.5 + 10.0 * t, np.zeros_like(t)], axis=1)[None])
    slowed = EgoState(54.0, 5.0)
    planner = Planner(STRAIGHT, CONSTANT)
    planner.decide(0.0, EgoState(50.0, 10.0), [])
    assert planner.first_conflict(0.6, slowed, [ghost]) is None
    assert Planner(STRAIGHT, CONSTANT).first_conflict(0.6, slowed, [ghost]) is not None
    unruled = Planner(STRAIGHT, replace(CONSTANT, follower_speed=None))
    unruled.decide(0.0, EgoState(50.0, 10.0), [])
    assert unruled.first_conflict(0.6, slowed, [ghost]) is not None
    beside = Obstacle(9, 0.0, 0.1, ghost.modes + np.array([2.5, 0.0]))  # seen 1 m behind
    assert planner.first_conflict(0.6, slowed, [beside]) is not None


def test_the_ego_stops_short_of_the_forecast_path_by_the_zone_margin():
    """A crossing vehicle whose forecast may be off sideways: the brake aims
    zone_margin_m further back along the route than the forecast path's edge."""
    ego = EgoState(0.0, 10.0)
    tight = Planner(STRAIGHT, replace(CONSTANT, zone_margin_m=0.0))
    wide = Planner(STRAIGHT, CONSTANT)
    near, far = (p.first_conflict(0.0, ego, [crossing(0.0, 1.5)]) for p in (wide, tight))
    assert near.ttc == far.ttc  # the conflict itself is the same
    assert far.distance - near.distance == pytest.approx(CONSTANT.zone_margin_m, abs=0.3)
    assert (
        tight.decide(0.0, ego, [crossing(0.0, 1.5)]).accel
        > wide.decide(0.0, ego, [crossing(0.0, 1.5)]).accel
    )  # it brakes harder to stop further back


def test_speed_planning_slows_early_to_let_a_crossing_vehicle_pass():
    """A vehicle crosses the ego's path at x = 30 m in 3 s, when the ego at 10 m/s would
    be there: the authors' rule drives on (TTC ≥ 2 s); the anticipating planner takes
    the gentlest deceleration whose plan reaches x = 30 m after the vehicle has gone."""
    ego = EgoState(0.0, 10.0)
    car = crossing(0.0, 3.0, x=30.0)
    plain = Planner(STRAIGHT, CONSTANT).decide(0.0, ego, [car])
    assert not plain.brake and plain.conflict is not None and plain.conflict.ttc >= 2.0
    cfg = replace(CONSTANT, yield_decels=(0.5, 1.0, 1.5, 2.0))
    planner = Planner(STRAIGHT, cfg)
    d = planner.decide(0.0, ego, [car])
    assert d.brake and not d.emergency and 0.5 <= -d.accel <= 2.0
    # the chosen plan is conflict-free, a gentler one is not
    assert planner.first_conflict(0.0, ego, [car], planner.brake_plan(ego, -d.accel)) is None
    gentler = [a for a in cfg.yield_decels if a < -d.accel]
    for a in gentler:
        assert planner.first_conflict(0.0, ego, [car], planner.brake_plan(ego, a)) is not None


def test_the_brake_plan_stops_where_the_kinematics_say():
    planner = Planner(STRAIGHT, CONSTANT)
    tau, s = planner.brake_plan(EgoState(5.0, 8.0), 2.0)
    assert s[-1] == pytest.approx(5.0 + 8.0**2 / (2 * 2.0))  # stands after 4 s
    assert np.all(np.diff(s) >= 0) and s[0] == 5.0
    with pytest.raises(ConfigError):
        PlannerConfig(yield_decels=(0.0,))
