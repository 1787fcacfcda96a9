import numpy as np
import pytest

from conductor.core.errors import ConfigError
from conductor.network.aoi import AoIModel, compliance, speed_bound_ms
from conductor.network.delay_table import lognormal_from_mean_p95
from conductor.network.links import MULTICAST_VARIANTS, MulticastDownlink, UnicastDownlink, Uplink


def _compose_many(model, edge_mean, edge_p95, k, n=4000, seed=0):
    rng = np.random.default_rng(seed)
    edge = lognormal_from_mean_p95(edge_mean, edge_p95, rng, n)
    return [model.compose(float(e), k, rng) for e in edge]


def test_terms_sum_to_the_total_and_sampling_is_seeded():
    model = AoIModel()
    a = model.compose(100.0, 5, np.random.default_rng(3))
    b = model.compose(100.0, 5, np.random.default_rng(3))
    assert a == b
    assert a.total == pytest.approx(sum(a.terms().values()))
    assert 0 <= a.consume < 50 and a.edge == 100.0 and a.drop_penalty == 0


def test_uplink_waits_for_the_slowest_received_contributor():
    draw = Uplink().draw(24, 16896, np.random.default_rng(1))
    assert draw.wait_ms == pytest.approx(np.nanmax(draw.delays_ms))
    assert np.isnan(draw.delays_ms[~draw.received]).all()


def test_drops_extend_aoi_in_planner_cycles():
    lossy = AoIModel(downlink=MulticastDownlink(prr=0.6))
    rng = np.random.default_rng(0)
    penalties = {lossy.compose(50.0, 3, rng).drop_penalty for _ in range(2000)}
    assert 0.0 in penalties and 50.0 in penalties and 100.0 in penalties
    assert all(p % 50.0 == 0 for p in penalties)


def test_exact_planner_phase():
    model = AoIModel()
    s = model.compose(80.0, 2, np.random.default_rng(0), planner_phase_ms=10.0)
    arrival = s.total - s.consume
    assert (arrival + s.consume - 10.0) % 50.0 == pytest.approx(0.0, abs=1e-9)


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
    few = [model4.compose(100.0, 5, rng, recipients=4).downlink for _ in range(3000)]
    many = [model4.compose(100.0, 5, rng, recipients=31).downlink for _ in range(3000)]
    assert np.percentile(many, 95) > 5 * np.percentile(few, 95)
    assert MULTICAST_VARIANTS["mbs-40"].mean_ms == 40.0


def test_speed_bound_and_compliance():
    assert speed_bound_ms(28.0) == pytest.approx(142.857, rel=1e-4)
    assert speed_bound_ms(10.0) == pytest.approx(300.0)
    assert speed_bound_ms(0.0) == pytest.approx(300.0)
    assert compliance(np.array([100.0, 299.0, 301.0, 500.0])) == 0.5
    assert compliance(np.array([100.0, 200.0]), speed_bound_ms(np.array([28.0, 14.0]))) == 1.0


def test_invalid_inputs():
    with pytest.raises(ConfigError):
        AoIModel().compose(100.0, 0, np.random.default_rng(0))
    with pytest.raises(ConfigError):
        AoIModel().compose(float("nan"), 3, np.random.default_rng(0))
    with pytest.raises(ConfigError, match="PRR"):
        MulticastDownlink(prr=1.2)
    with pytest.raises(ConfigError):
        Uplink().draw(0, 1000, np.random.default_rng(0))
    with pytest.raises(ConfigError):
        speed_bound_ms(-1.0)
