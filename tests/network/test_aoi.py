import numpy as np
import pytest

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.errors import ConfigError
from conductor.network.aoi import AoIModel, compliance, speed_bound_ms
from conductor.network.delay_table import lognormal_from_mean_p95
from conductor.network.links import MULTICAST_VARIANTS, MulticastDownlink, UnicastDownlink, Uplink
from conductor.network.transport import Trip


def _message(agent_id, t=0.0, kind=AgentKind.CAV, nbytes=16896):
    return FeatureMessage(agent_id, kind, t, np.eye(4), b"\0" * nbytes)


def _fused(model, k, rng):
    """The arrived trips of K contributors sending at once (RSU first)."""
    msgs = [_message(0, kind=AgentKind.RSU)] + [_message(i) for i in range(1, k)]
    got = [t for t in model.trips(msgs, k, rng) if t.arrived]
    return got or [Trip(msgs[0], 15.0, 20.0)]


def _compose_many(model, edge_mean, edge_p95, k, n=1500, seed=0):
    rng = np.random.default_rng(seed)
    edge = lognormal_from_mean_p95(edge_mean, edge_p95, rng, n)
    return [model.compose(_fused(model, k, rng), float(e), rng) for e in edge]


def test_the_upstream_age_is_that_of_the_last_fused_message_to_arrive():
    model = AoIModel()
    early = Trip(_message(0, t=10.0, kind=AgentKind.RSU), 12.0, 5.0)  # in at 10.017 s
    late = Trip(_message(3, t=10.0), 14.0, 41.0)  # in at 10.055 s
    s = model.compose([early, late], 60.0, np.random.default_rng(3), planner_phase_ms=0.0)
    assert (s.backbone, s.uplink, s.skew) == (14.0, 41.0, 0.0)
    # The world model leaves the edge 55 ms (arrival) + 60 (edge) + 3 (serialize) after
    # sensing; the planner ticks on multiples of 50 ms of that clock.
    leave = 55.0 + 60.0 + 3.0
    assert s.upstream == pytest.approx(leave)
    consumed = leave + s.downlink + s.deserialize + s.consume
    assert consumed % 50.0 == pytest.approx(0.0, abs=1e-6) or consumed % 50.0 == pytest.approx(
        50.0, abs=1e-6
    )
    assert s.total == pytest.approx(consumed + s.drop_penalty)


def test_an_older_fused_input_adds_its_extra_age_as_skew():
    old = Trip(_message(2, t=9.9), 15.0, 10.0)  # a late packet of the previous frame
    new = Trip(_message(0, t=10.0, kind=AgentKind.RSU), 15.0, 20.0)
    s = AoIModel().compose([new, old], 50.0, np.random.default_rng(0))
    assert s.skew == pytest.approx(100.0)  # t_represent is the older input's 9.9 s
    assert s.upstream == pytest.approx(100.0 + 35.0 + 50.0 + 3.0)


def test_trips_take_one_draw_per_message_with_its_own_payload():
    model = AoIModel()
    msgs = [_message(i, nbytes=n) for i, n in enumerate((1000, 16896, 16896))]
    a = model.trips(msgs, 31, np.random.default_rng(5))
    b = model.trips(msgs, 31, np.random.default_rng(5))
    assert a == b and [t.message for t in a] == msgs
    # Small packets are faster: the mean over many draws follows the table's payload axis.
    rng = np.random.default_rng(1)
    small = [model.trips(msgs[:1], 31, rng)[0].uplink_ms for _ in range(400)]
    big = [model.trips(msgs[1:2], 31, rng)[0].uplink_ms for _ in range(400)]
    assert np.nanmean(small) < np.nanmean(big)
    wired = AoIModel(rsu_wired=True).trips([_message(0, kind=AgentKind.RSU)], 31, rng)
    assert wired[0].uplink_ms == 0.0 and wired[0].arrived


def test_uplink_waits_for_the_slowest_received_contributor():
    draw = Uplink().draw(24, 16896, np.random.default_rng(1))
    assert draw.wait_ms == pytest.approx(np.nanmax(draw.delays_ms))
    assert np.isnan(draw.delays_ms[~draw.received]).all()


def test_drops_extend_aoi_in_planner_cycles():
    lossy = AoIModel(downlink=MulticastDownlink(prr=0.6))
    rng = np.random.default_rng(0)
    penalties = {lossy.compose(_fused(lossy, 3, rng), 50.0, rng).drop_penalty for _ in range(2000)}
    assert 0.0 in penalties and 50.0 in penalties and 100.0 in penalties
    assert all(p % 50.0 == 0 for p in penalties)


def test_paper_joint_inside_and_static_outside_the_bound_at_n24():
    model = AoIModel()
    # Paper §5.6: Joint edge latency 71-123 ms with p95 < 150 ms, fusing few CAVs;
    # Static edge p95 233 ms at N = 24, fusing all 24.
    joint = [s.total for s in _compose_many(model, 123.0, 148.0, k=5)]
    static = [s.total for s in _compose_many(model, 200.0, 233.0, k=24)]
    assert np.percentile(joint, 95) < 300.0
    assert np.percentile(static, 95) > 300.0
    assert compliance(np.array(joint)) > compliance(np.array(static))


def test_unicast_counterfactual_grows_with_recipients():
    model4 = AoIModel(downlink=UnicastDownlink())
    rng = np.random.default_rng(0)
    fused = _fused(model4, 5, rng)
    few = [model4.compose(fused, 100.0, rng, recipients=4).downlink for _ in range(3000)]
    many = [model4.compose(fused, 100.0, rng, recipients=31).downlink for _ in range(3000)]
    assert np.percentile(many, 95) > 5 * np.percentile(few, 95)
    assert MULTICAST_VARIANTS["mbs-40"].mean_ms == 40.0


def test_speed_bound_and_compliance():
    assert speed_bound_ms(28.0) == pytest.approx(142.857, rel=1e-4)
    assert speed_bound_ms(10.0) == pytest.approx(300.0)
    assert speed_bound_ms(0.0) == pytest.approx(300.0)
    assert compliance(np.array([100.0, 299.0, 301.0, 500.0])) == 0.5
    assert compliance(np.array([100.0, 200.0]), speed_bound_ms(np.array([28.0, 14.0]))) == 1.0


def test_invalid_inputs():
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError):
        AoIModel().compose([], 100.0, rng)
    with pytest.raises(ConfigError):
        AoIModel().compose([Trip(_message(0), 15.0, float("nan"))], 100.0, rng)  # lost
    with pytest.raises(ConfigError):
        AoIModel().compose([Trip(_message(0), 15.0, 20.0)], float("nan"), rng)
    with pytest.raises(ConfigError, match="PRR"):
        MulticastDownlink(prr=1.2)
    with pytest.raises(ConfigError):
        Uplink().draw(0, 1000, np.random.default_rng(0))
    with pytest.raises(ConfigError):
        speed_bound_ms(-1.0)
