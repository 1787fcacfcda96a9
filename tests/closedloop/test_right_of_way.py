import numpy as np
import pytest

from conductor.closedloop.planner import EgoState, Obstacle, Planner, PlannerConfig, Route
from conductor.closedloop.right_of_way import SignalExpectation
from conductor.closedloop.scenarios import WEST, ltap, movement_of
from conductor.core.errors import ConfigError
from conductor.sim.signals import Light
from conductor.sim.simulator import LocaleSimulator


@pytest.fixture(scope="module")
def junction():
    """The LTAP/OD junction at its run's start: the N/S left arrow green, E/W red."""
    sim = LocaleSimulator(ltap("clear", 0, 0).sim, 0)
    m = movement_of(sim.locale, WEST, "straight", 1)
    lane = sim.locale.lane(sim.locale.movements[m].lanes[0]).polyline
    line, direction = lane[-1], (lane[-1] - lane[-2]) / np.hypot(*(lane[-1] - lane[-2]))
    assert sim.traffic.signals.state(0.0)[m] == Light.RED
    return sim, m, line, direction


def approaching(line, direction, before_m: float, speed: float, track_id: int = 5) -> Obstacle:
    """A car whose front is ``before_m`` before the stop line, driving at ``speed``
    along the lane, forecast at constant velocity for 4 s."""
    t = np.arange(41)[:, None] * 0.1
    start = line - direction * (before_m + 2.3)
    return Obstacle(track_id, 0.0, 0.1, (start + t * speed * direction)[None], size=(4.6, 1.9))


def front_past_line(ob: Obstacle, line, direction) -> float:
    """How far the front of any mode's sample goes past the line (negative: short)."""
    return float(((ob.modes - line) @ direction).max() + ob.size[0] / 2)


def test_a_car_that_can_still_stop_at_its_red_is_held_at_the_line(junction):
    sim, _, line, direction = junction
    rules = SignalExpectation(sim.locale, sim.traffic.signals, decel=4.0)
    far = approaching(line, direction, 40.0, 13.0)  # needs 2.1 m/s² to stop
    assert front_past_line(far, line, direction) > 10.0
    held = rules.apply([far], 0.0)[0]
    assert front_past_line(held, line, direction) == pytest.approx(0.0, abs=1e-6)
    # it still drives towards the line until it would pass it
    np.testing.assert_allclose(held.modes[0, :20], far.modes[0, :20])


def test_a_car_too_close_to_stop_or_with_a_green_is_checked_as_forecast(junction):
    sim, _, line, direction = junction
    rules = SignalExpectation(sim.locale, sim.traffic.signals, decel=4.0)
    near = approaching(line, direction, 15.0, 13.0)  # would need 5.6 m/s²
    assert rules.apply([near], 0.0)[0] is near
    # a harder braking expectation holds it again
    lenient = SignalExpectation(sim.locale, sim.traffic.signals, decel=6.0)
    assert front_past_line(lenient.apply([near], 0.0)[0], line, direction) < 1e-6
    # the E/W through phase: green for it
    green_t = next(
        t
        for t in np.arange(0.0, 200.0, 0.5)
        if sim.traffic.signals.state(t)[junction[1]] == Light.GREEN
    )
    far = approaching(line, direction, 40.0, 13.0)
    assert rules.apply([far], float(green_t))[0] is far


def test_a_car_that_can_no_longer_stop_is_also_checked_running_its_red(junction):
    """Its forecast has it stopping at the line anyway (a predictor's prior): with the
    mirror rule the planner also checks it going on at its speed, as its second mode;
    without it, the forecast is all there is. A car that can still stop, or has a
    green, gets no such mode."""
    from conductor.closedloop.right_of_way import hold_at_line, stop_lines

    sim, m, line, direction = junction
    near = approaching(line, direction, 15.0, 13.0)  # would need 5.6 m/s²
    stop_line = next(sl for sl in stop_lines(sim.locale) if m in sl.movements)
    stops = Obstacle(
        near.track_id, 0.0, 0.1, hold_at_line(near.modes, stop_line, 2.3), size=near.size,
        velocity=13.0 * direction,
    )  # fmt: skip
    assert front_past_line(stops, line, direction) < 1e-6
    plain = SignalExpectation(sim.locale, sim.traffic.signals, decel=4.0)
    assert plain.apply([stops], 0.0)[0] is stops
    rules = SignalExpectation(sim.locale, sim.traffic.signals, decel=4.0, runners=True)
    out = rules.apply([stops], 0.0)[0]
    assert out.modes.shape[0] == 2
    np.testing.assert_allclose(out.modes[0], stops.modes[0])  # its best mode stays first
    runs = Obstacle(5, 0.0, 0.1, out.modes[1:], size=near.size)
    assert front_past_line(runs, line, direction) == pytest.approx(13.0 * 4.0 - 15.0, abs=0.05)
    far = approaching(line, direction, 40.0, 13.0)  # can still stop: held, one mode
    held = rules.apply([far], 0.0)[0]
    assert held.modes.shape[0] == 1 and front_past_line(held, line, direction) < 1e-6
    green_t = next(
        t for t in np.arange(0.0, 200.0, 0.5) if sim.traffic.signals.state(t)[m] == Light.GREEN
    )
    assert rules.apply([stops], float(green_t))[0] is stops


def test_only_cars_in_the_lane_and_heading_along_it_are_expected_to_stop(junction):
    sim, _, line, direction = junction
    rules = SignalExpectation(sim.locale, sim.traffic.signals, decel=4.0)
    normal = np.array([-direction[1], direction[0]])
    base = approaching(line, direction, 40.0, 13.0)
    beside = Obstacle(6, 0.0, 0.1, base.modes + 30.0 * normal, size=base.size)
    backwards = Obstacle(7, 0.0, 0.1, base.modes[:, ::-1].copy(), size=base.size)
    out = rules.apply([beside, backwards], 0.0)
    assert out[0] is beside and out[1] is backwards


def test_the_expectation_is_what_lets_the_ego_go_on_its_arrow(junction):
    """The ego crosses the car's lane 8 m past its stop line in 3 s, when the car's
    constant-velocity forecast puts it there too: a conflict for the authors' check;
    held at its red, no conflict."""
    sim, _, line, direction = junction
    crossing = line + direction * 8.0
    normal = np.array([-direction[1], direction[0]])
    route = Route(np.stack([crossing - 30.0 * normal, crossing + 30.0 * normal]))
    car = approaching(line, direction, 31.0 - 13.0 * 0.0, 13.0)  # front at the point at ≈ 3 s
    ego = EgoState(0.0, 10.0)
    plain = Planner(route, PlannerConfig(target_speed=10.0, horizon_s=4.0))
    assert plain.first_conflict(0.0, ego, [car]) is not None
    rules = SignalExpectation(sim.locale, sim.traffic.signals, decel=4.0)
    assert plain.first_conflict(0.0, ego, rules.apply([car], 0.0)) is None


def test_bad_decelerations_are_refused(junction):
    sim = junction[0]
    with pytest.raises(ConfigError):
        SignalExpectation(sim.locale, sim.traffic.signals, decel=0.0)
    with pytest.raises(ConfigError):
        PlannerConfig(expect_stop_decel=-1.0)


def test_a_mode_into_a_green_movement_is_left_as_it_is(junction):
    """The threat's lane carries the red through and a green right turn: a mode that
    turns right is not held, the straight one beside it is."""
    sim, m, line, direction = junction
    right = next(
        mv
        for mv in sim.locale.movements
        if mv.lanes[0] == sim.locale.movements[m].lanes[0] and mv.turn == "right"
    )
    assert sim.traffic.signals.state(0.0)[right.id] != Light.RED
    turn = sim.locale.lane(right.lanes[1]).polyline
    straight = approaching(line, direction, 30.0, 13.0).modes[0]
    approach = straight[straight @ direction < line @ direction - 2.3]
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(turn, axis=0).T))])
    s = np.linspace(0.0, arc[-1], len(straight) - len(approach))
    turning = np.concatenate(
        [approach, np.stack([np.interp(s, arc, turn[:, 0]), np.interp(s, arc, turn[:, 1])], 1)]
    )
    ob = Obstacle(9, 0.0, 0.1, np.stack([turning, straight]), size=(4.6, 1.9))
    rules = SignalExpectation(sim.locale, sim.traffic.signals, decel=4.0)
    out = rules.apply([ob], 0.0)[0]
    np.testing.assert_allclose(out.modes[0], turning)
    assert front_past_line(Obstacle(9, 0.0, 0.1, out.modes[1:]), line, direction) < 1e-6


def test_the_stopping_test_reads_the_tracked_speed_not_a_reused_forecasts_first_step(junction):
    """A red-runner 15 m before its line at 13 m/s whose forecast was reused from an
    earlier update: its waypoints lag the track by 1.0 m (inside the cache's divergence
    radius), so the step from the track to the first waypoint reads 3 m/s. On that
    step alone it would look able to stop; on its tracked velocity it cannot."""
    sim, _, line, direction = junction
    rules = SignalExpectation(sim.locale, sim.traffic.signals, decel=4.0)
    near = approaching(line, direction, 15.0, 13.0)
    lagging = near.modes.copy()
    lagging[:, 1:] -= 1.0 * direction
    untracked = Obstacle(5, 0.0, 0.1, lagging, size=near.size)
    assert front_past_line(rules.apply([untracked], 0.0)[0], line, direction) < 1e-6
    tracked = Obstacle(5, 0.0, 0.1, lagging, size=near.size, velocity=13.0 * direction)
    assert rules.apply([tracked], 0.0)[0] is tracked
    # and a slow tracked car at the same place is still expected to stop
    slow = Obstacle(5, 0.0, 0.1, lagging, size=near.size, velocity=3.0 * direction)
    assert front_past_line(rules.apply([slow], 0.0)[0], line, direction) < 1e-6


def test_an_obstacle_refuses_a_bad_velocity():
    with pytest.raises(ConfigError):
        Obstacle(1, 0.0, 0.1, np.zeros((1, 3, 2)), velocity=np.array([np.nan, 0.0]))
    with pytest.raises(ConfigError):
        Obstacle(1, 0.0, 0.1, np.zeros((1, 3, 2)), velocity=np.zeros(3))
