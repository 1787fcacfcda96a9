"""The overtake manoeuvre on a hand-built straight road: the ego drives along +x in its
lane (y = 0), the oncoming lane's centre is at y = 3.5."""

import numpy as np
import pytest

from conductor.closedloop.overtake import Lead, Overtake, OvertakeConfig
from conductor.closedloop.planner import EgoState, Obstacle, PlannerConfig, Route
from conductor.core.errors import ConfigError

TARGET = 50.0 / 3.6
EGO = (4.6, 1.9)


def road(lateral=None) -> Route:
    x = np.arange(0.0, 400.0, 0.5)
    y = np.zeros_like(x) if lateral is None else np.interp(x, *lateral, left=0.0, right=0.0)
    return Route(np.stack([x, y], axis=1))


def manoeuvre(**kw) -> Overtake:
    return Overtake(road, PlannerConfig(), EGO, OvertakeConfig(**kw))


def truck(s: float, speed: float = 3.0) -> Lead:
    return Lead(s, speed, 8.5, 2.5, (s, 0.0), 0.0)


def oncoming(x: float, t0: float = 0.0, speed: float = 13.0, steps: int = 41) -> Obstacle:
    """A car in the oncoming lane driving towards -x at ``speed``."""
    k = np.arange(steps) * 0.1
    path = np.stack([x - speed * k, np.full(steps, 3.5)], axis=1)
    return Obstacle(7, t0, 0.1, path[None], True, (4.6, 1.9), np.pi)


def test_with_the_oncoming_lane_empty_the_ego_passes_out_beside_and_back_past_the_lead():
    ot = manoeuvre()
    ego, lead = EgoState(50.0, 8.0), truck(70.0)  # bumper gap 13.45 m
    done = ot.step(0.0, ego, lead, [], TARGET)
    assert done is not None and ot.committed is done
    out, full, back, end = done.knots
    assert (out, full) == (50.0, 62.0) and list(done.offsets) == [0.0, 3.5, 3.5, 0.0]
    # the return starts where the ego (on its go plan) has its rear 3 m ahead of the
    # lead's front, which has driven on at 3 m/s meanwhile
    tau, s = ot._go(ego, TARGET)
    k = int(np.argmin(np.abs(s - back)))
    lead_front = lead.s + lead.speed * tau[k] + lead.length / 2
    assert s[k] - EGO[0] / 2 - lead_front == pytest.approx(3.0, abs=0.6)
    assert end == back + 12.0
    assert ot.step(0.1, ego, lead, [], TARGET) is None  # committed once


def test_an_oncoming_car_holds_the_ego_behind_the_lead_until_it_has_passed():
    ot = manoeuvre()
    ego, lead = EgoState(50.0, 3.0), truck(64.0)
    assert ot.step(0.0, ego, lead, [oncoming(120.0)], TARGET) is None
    assert ot.committed is None
    # 5 s later the car is 65 m behind the ego (which kept its place behind the lead)
    passed = oncoming(120.0 - 13.0 * 5.0, t0=5.0)
    later = EgoState(65.0, 3.0)
    assert ot.step(5.0, later, truck(79.0), [passed], TARGET) is not None


def test_traffic_moving_the_egos_way_does_not_hold_it_but_a_standing_car_does():
    """A van beside the lead at its speed whose second forecast mode swerves across the
    oncoming lane is what the ego overtakes; a car standing in the oncoming lane is
    what it waits for."""
    k = np.arange(41) * 0.1
    straight = np.stack([70.0 + 3.0 * k, np.full(41, -3.5)], axis=1)
    swerve = np.stack([70.0 + 3.0 * k, -3.5 + 2.0 * k], axis=1)
    van = Obstacle(5, 0.0, 0.1, np.stack([straight, swerve]), True, (5.3, 2.05), 0.0)
    standing = Obstacle(6, 0.0, 0.1, np.tile([[[95.0, 3.5]]], (1, 41, 1)), True)
    ego, lead = EgoState(50.0, 8.0), truck(70.0)
    assert manoeuvre().step(0.0, ego, lead, [van], TARGET) is not None
    assert manoeuvre().step(0.0, ego, lead, [van, standing], TARGET) is None


def test_a_far_or_fast_lead_is_not_passed():
    ot = manoeuvre()
    assert ot.step(0.0, EgoState(0.0, 8.0), truck(40.0), [], TARGET) is None  # 33 m gap
    assert ot.step(0.0, EgoState(0.0, 8.0), truck(20.0, speed=12.5), [], TARGET) is None
    assert ot.step(0.0, EgoState(0.0, 8.0), None, [], TARGET) is None


def test_the_ego_follows_the_lead_slowing_when_it_closes_in():
    ot = manoeuvre()
    closing = ot.follow_accel(EgoState(50.0, 8.0), truck(64.0), TARGET)
    far = ot.follow_accel(EgoState(0.0, 8.0), truck(200.0), TARGET)
    steady = ot.follow_accel(EgoState(50.0, 3.0), truck(50.0 + 6.55 + 6.5), TARGET)
    assert closing < -1.0 and far > 1.0 and abs(steady) < 0.5
    ot.step(0.0, EgoState(50.0, 8.0), truck(70.0), [], TARGET)
    assert ot.follow_accel(EgoState(50.0, 8.0), truck(64.0), TARGET) == np.inf  # passing


def test_a_pass_the_ego_fell_behind_returns_later_never_earlier():
    ot = manoeuvre()
    done = ot.step(0.0, EgoState(50.0, 8.0), truck(70.0), [], TARGET)
    assert done is not None
    back = done.knots[2]
    # 2 s on, the ego braked to 4 m/s at 60 m while the truck drove on to 76 m
    later = ot.extend(EgoState(60.0, 4.0), truck(76.0), TARGET)
    assert later is not None and later.knots[2] > back and later.knots[:2].tolist() == [50.0, 62.0]
    assert ot.extend(EgoState(70.0, TARGET), truck(70.0), TARGET) is None  # ahead of plan


def test_bad_overtake_configs_are_config_errors():
    with pytest.raises(ConfigError):
        OvertakeConfig(ramp_m=0.0)
    with pytest.raises(ConfigError):
        OvertakeConfig(return_gap_m=-1.0)
