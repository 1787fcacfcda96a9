import numpy as np
import pytest

from conductor.closedloop.lane_keeping import LaneKeeping
from conductor.closedloop.planner import EgoState, Obstacle, Planner, PlannerConfig, Route
from conductor.closedloop.scenarios import NORTH, movement_of, overtake
from conductor.core.errors import ConfigError
from conductor.sim.simulator import LocaleSimulator


@pytest.fixture(scope="module")
def road():
    """The overtake's junction: the north arm's southbound approach lane (the ego's)
    and the northbound exit lane beside it (the oncoming car's), 3.5 m apart."""
    sim = LocaleSimulator(overtake("clear", 0, 0).sim, 0)
    m = movement_of(sim.locale, NORTH, "straight", 0)
    approach = sim.locale.lane(sim.locale.movements[m].lanes[0]).polyline
    p, q = approach[0], approach[-1]
    south = (q - p) / np.hypot(*(q - p))
    east = np.array([-south[1], south[0]])  # left of a southbound car: towards the exit
    # the point 45 m before the stop line on the approach's centre line (a 4 s forecast
    # at 10 m/s stays on the straight approach)
    here = q - 45.0 * south
    return sim.locale, here, south, east


def drive(start, direction, speed, drift=None, track_id=5) -> Obstacle:
    """A car at ``start`` forecast at ``speed`` along ``direction`` for 4 s, drifting
    ``drift(t)`` metres sideways (towards +``direction``'s left)."""
    t = np.arange(41) * 0.1
    left = np.array([-direction[1], direction[0]])
    side = np.zeros_like(t) if drift is None else drift(t)
    modes = start + t[:, None] * speed * direction + side[:, None] * left
    yaw = float(np.arctan2(direction[1], direction[0]))
    return Obstacle(track_id, 0.0, 0.1, modes[None], size=(4.6, 1.9), yaw=yaw)


def test_a_forecast_drifting_off_its_lane_keeps_the_cars_offset(road):
    locale, here, south, east = road
    keep = LaneKeeping(locale)
    # northbound in the exit lane, 0.3 m off its centre, its forecast drifting 1.25 m
    # towards the southbound lane by 2 s (0.6 m/s sideways)
    start = here + 3.5 * east - 0.3 * east
    north = -south
    ob = drive(start, north, 10.0, drift=lambda t: 0.625 * t)  # its left is west
    kept = keep.keep(ob).modes[0]
    lateral = (kept - (here + 3.5 * east)) @ east
    np.testing.assert_allclose(lateral, -0.3, atol=0.05)
    along = (kept - start) @ north
    np.testing.assert_allclose(along, (ob.modes[0] - start) @ north, atol=1e-6)


def test_the_kept_forecast_no_longer_stops_an_ego_in_the_next_lane(road):
    locale, here, south, east = road
    route = Route(np.stack([here - 40.0 * south, here + 40.0 * south]))
    planner = Planner(route, PlannerConfig())
    ego = EgoState(s=40.0, speed=3.0)  # following a truck at 3 m/s
    car = drive(here + 3.5 * east + 30.0 * south, -south, 12.0, drift=lambda t: 0.625 * t)
    assert planner.first_conflict(0.0, ego, [car]) is not None
    assert planner.first_conflict(0.0, ego, LaneKeeping(locale).apply([car])) is None


def test_vehicles_off_the_lanes_or_heading_across_them_are_left_as_they_are(road):
    locale, here, south, east = road
    keep = LaneKeeping(locale)
    # northbound in the southbound lane (against its direction): nothing agrees
    wrong_way = drive(here, -south, 10.0)
    assert keep.keep(wrong_way) is wrong_way
    # parked 12 m off any lane
    parked = drive(here + 12.0 * east, south, 0.0)
    assert keep.keep(parked) is parked
    # a car whose box already heads 40° across the lanes has begun to swerve: its
    # forecast is checked as it is
    across = np.array([np.cos(np.radians(40)), np.sin(np.radians(40))])
    across = across[0] * south + across[1] * east
    swerve = drive(here, across, 10.0)
    assert keep.keep(swerve) is swerve


def test_forecasts_that_veer_cut_across_or_wander_are_kept_to_the_lane(road):
    locale, here, south, east = road
    keep = LaneKeeping(locale)
    # veering 7° off the road (dev seed 1 of the clear overtake, Static: the ego pulled
    # out in front of the oncoming car), cutting across at 45° into the outer lane and
    # beyond (the van beside the truck, Joint, into the ego's lane), wandering ±0.3 m
    # while creeping (a queued car)
    rng = np.random.default_rng(0)
    for speed, drift in (
        (10.0, lambda t: -1.2 * t),
        (10.0, lambda t: np.where(t > 1.0, -10.0 * (t - 1.0), 0.0)),
        (0.5, lambda t: rng.uniform(-0.3, 0.3, t.shape)),
    ):
        car = drive(here, south, speed, drift=drift)
        kept = keep.keep(car).modes[0]
        origin = float((car.modes[0, 0] - here) @ east)  # the car's own offset
        np.testing.assert_allclose((kept - here) @ east, origin, atol=1e-6)
        np.testing.assert_allclose((kept - here) @ south, (car.modes[0] - here) @ south)
    # the ego's own detections are not forecasts
    local = Obstacle(-1, 0.0, 1.0, here[None, None], edge=False)
    assert keep.apply([local])[0] is local


def test_a_still_car_keeps_its_place(road):
    locale, here, south, east = road
    keep = LaneKeeping(locale)
    still = drive(here + 0.4 * east, south, 0.0)
    kept = keep.keep(still)
    assert kept is not still  # on its lane, heading along it: kept to it
    np.testing.assert_allclose(kept.modes, still.modes, atol=1e-6)


def test_lane_keeping_rejects_bad_settings(road):
    with pytest.raises(ConfigError):
        LaneKeeping(road[0], half_width=0.0)
    with pytest.raises(ConfigError):
        LaneKeeping(road[0], aligned_cos=1.0)


def test_a_drift_towards_the_next_lane_of_the_same_direction_stays_in_its_own(road):
    locale, here, south, east = road
    # northbound in the inner exit lane, drifting east towards the outer one (3.5 m
    # farther east) by 2.4 m at 4 s: kept in the inner lane, not moved to the outer
    start = here + 3.5 * east
    car = drive(start, -south, 10.0, drift=lambda t: -0.6 * t)  # its right is east
    kept = LaneKeeping(locale).keep(car).modes[0]
    np.testing.assert_allclose((kept - start) @ east, 0.0, atol=1e-6)


def test_only_the_checked_modes_are_kept_and_a_repeated_world_model_gives_the_same(road):
    locale, here, south, east = road
    keep = LaneKeeping(locale)
    one = drive(here, south, 10.0, drift=lambda t: 0.5 * t)
    two = Obstacle(5, 0.0, 0.1, np.concatenate([one.modes, one.modes]), size=one.size, yaw=one.yaw)
    first = keep.apply([two], modes=1)[0]
    np.testing.assert_allclose((first.modes[0] - here) @ east, 0.0, atol=1e-6)
    np.testing.assert_array_equal(first.modes[1], two.modes[1])  # not checked: as it is
    again = keep.apply([Obstacle(5, 0.0, 0.1, two.modes.copy(), size=one.size, yaw=one.yaw)], 1)
    np.testing.assert_array_equal(again[0].modes, first.modes)
