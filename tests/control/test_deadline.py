import numpy as np
import pytest

from conductor.control.controller import Controller, ControllerConfig
from conductor.control.cost_model import CostProfile, LinearCost
from conductor.control.deadline import (
    DeadlineConfig,
    NetworkDeadline,
    RecipientSpeeds,
    aoi_bound_ms,
)
from conductor.core.errors import ConfigError


def test_the_bound_follows_the_braking_reserve():
    assert aoi_bound_ms(14.0) == pytest.approx(300.0)  # the paper's 14 m/s
    assert aoi_bound_ms(28.0) == pytest.approx(150.0)
    assert aoi_bound_ms(0.0) == 300.0 and aoi_bound_ms(float("nan")) == 300.0
    assert aoi_bound_ms(5.0) == 300.0  # slow recipients keep the paper's bound


def test_the_deadline_buys_back_the_networks_tail_and_stays_clamped():
    cfg = DeadlineConfig(initial_ms=130.0, min_samples=5, window=20, margin_ms=10.0)
    d = NetworkDeadline(cfg)
    assert d.deadline_ms == 130.0  # no history: the configured D
    for _ in range(10):
        d.observe(aoi_ms=200.0, edge_ms=50.0)  # 150 ms outside the edge
    assert d.deadline_ms == pytest.approx(300.0 - 150.0 - 10.0)
    for _ in range(20):
        d.observe(aoi_ms=350.0, edge_ms=50.0)  # the network's tail grew to 300 ms
    assert d.deadline_ms == 40.0  # clamped at min_ms
    for _ in range(20):
        d.observe(aoi_ms=80.0, edge_ms=50.0)  # a fast network: 30 ms
    assert d.deadline_ms == 250.0  # clamped at max_ms
    d.set_bound(150.0)  # a recipient at 28 m/s
    assert d.deadline_ms == pytest.approx(150.0 - 30.0 - 10.0)
    d.observe(float("nan"), 10.0)
    d.observe(10.0, 50.0)  # negative remainder: not a sample
    assert d.network_p95_ms == pytest.approx(30.0)
    with pytest.raises(ConfigError):
        DeadlineConfig(initial_ms=20.0, min_ms=40.0)


def test_the_default_deadline_leaves_room_for_the_rare_lost_world_model():
    # 2 of 50 deliveries (4 %) a cycle late (a lost world model): 100 ms outside the
    # edge, 200 ms for those. Every update fits 300 ms only if D_t + 200 <= 300 - margin.
    d = NetworkDeadline(DeadlineConfig())
    for i in range(50):
        late = i % 17 == 16
        d.observe(aoi_ms=(300.0 if late else 200.0), edge_ms=100.0)
    assert d.deadline_ms + 200.0 <= 300.0 - DeadlineConfig().margin_ms + 1e-9
    q95 = NetworkDeadline(DeadlineConfig(quantile=0.95))
    for i in range(50):
        q95.observe(aoi_ms=(300.0 if i % 17 == 16 else 200.0), edge_ms=100.0)
    assert q95.deadline_ms > d.deadline_ms + 20.0  # the q95 does not see them


def test_speeds_come_from_poses_over_a_baseline():
    s = RecipientSpeeds(baseline_s=0.5)
    for i in range(11):  # 10 m/s along x, with ±0.1 m of localization error
        t = 0.1 * i
        s.observe(7, t, np.array([10.0 * t + (0.1 if i % 2 else -0.1), 0.0]))
        if i < 5:
            assert s.speed(7) == 0.0  # less than the baseline of history
    assert s.speed(7) == pytest.approx(10.0, abs=0.4)
    s.observe(7, 0.5, np.array([0.0, 0.0]))  # not newer: ignored
    assert s.speed(7) == pytest.approx(10.0, abs=0.4)
    s.observe(8, 0.9, np.array([np.nan, 0.0]))  # not finite: ignored
    assert s.fastest() == pytest.approx(10.0, abs=0.4) and s.speed(8) == 0.0
    s.forget_before(1.5)
    assert s.fastest() == 0.0


FLAT = CostProfile(
    "flat",
    "t",
    LinearCost(5.0, (0.0, 0.0)),
    LinearCost(10.0, (10.0,)),
    LinearCost(10.0),
    LinearCost(0.0, (0.0,)),
    LinearCost(10.0, (2.0,)),
    LinearCost(5.0),
)


def _evidence(n):
    from conductor.control.selection import Contributions

    return Contributions(np.arange(n), np.ones(n), np.ones(n, np.int64))


def test_a_slower_network_makes_the_controller_fuse_fewer_cavs():
    picks = {}
    for rest in (60.0, 150.0, 220.0):
        ctl = Controller(FLAT, ControllerConfig(deadline_ms=130.0, object_weight=100.0))
        for _ in range(20):
            ctl.observe_delivery(aoi_ms=rest + 100.0, edge_ms=100.0)
        picks[rest] = ctl.plan(13, 12, _evidence(12)).k_cav
    # D_t = 300 − rest − 15: 225, 135, 65 ms; each CAV costs 10 ms over 30 ms fixed.
    assert picks == {60.0: 12, 150.0: 10, 220.0: 3}
    fixed = Controller(FLAT, ControllerConfig(deadline_ms=130.0, deadline_mode="fixed"))
    for _ in range(20):
        fixed.observe_delivery(aoi_ms=320.0, edge_ms=100.0)
    assert fixed.deadline_ms == 130.0


def test_priced_ages_leave_the_tail_and_are_paid_by_the_sets_that_bring_them():
    from conductor.control.selection import Contributions

    # Every update: 150 ms outside the edge, of which 80 ms is the fused CAV's sense age.
    def controller(pricing: bool) -> Controller:
        cfg = ControllerConfig(deadline_ms=130.0, object_weight=100.0, age_pricing=pricing)
        ctl = Controller(FLAT, cfg)
        for _ in range(20):
            ctl.observe_delivery(aoi_ms=250.0, edge_ms=100.0, age_ms=80.0)
        return ctl

    unpriced, priced = controller(False), controller(True)
    assert unpriced.deadline_ms == pytest.approx(300.0 - 150.0 - 15.0)
    assert priced.deadline_ms == pytest.approx(300.0 - 70.0 - 15.0)
    # Four CAVs, each bringing one object: two young (0, 5 ms), two old (100, 120 ms).
    ages = np.array([100.0, 0.0, 120.0, 5.0])
    full = Contributions(np.array([0, 2, 1, 3]), np.ones(4), np.ones(4, np.int64))
    young = Contributions(np.array([1, 3]), np.ones(2), np.ones(2, np.int64))
    plan = priced.plan_orders(5, 4, [(5.0, young), (120.0, full)], ages)
    # D_t 215: the young pair costs 30 + 20 + 5; the whole order 30 + 40 + 120 = 190 fits
    # too and brings two objects more
    assert (plan.k_cav, plan.age_cap_ms, plan.age_ms) == (4, 120.0, 120.0)
    # With a tighter tail the old CAVs no longer fit, and the young order wins.
    for _ in range(50):
        priced.observe_delivery(aoi_ms=300.0, edge_ms=100.0, age_ms=80.0)
    assert priced.deadline_ms == pytest.approx(300.0 - 120.0 - 15.0)
    plan = priced.plan_orders(5, 4, [(5.0, young), (120.0, full)], ages)
    assert (plan.k_cav, plan.age_cap_ms, plan.age_ms) == (2, 5.0, 5.0)
    # the unrestricted order alone stops before its second (120 ms old) CAV
    assert priced.plan_orders(5, 4, [(120.0, full)], ages).k_cav == 1
    # Without pricing the ages change nothing in the search.
    assert unpriced.plan_orders(5, 4, [(120.0, full)], ages).age_ms == 0.0


def test_a_few_deliveries_bound_the_next_one_by_a_prediction_interval():
    # The next delivery's tail passes the sample q99 of 5 deliveries about 1 time in 6
    # (it is their max); the normal prediction bound holds it near the 1 % asked for.
    rng = np.random.default_rng(0)
    rules = {r: DeadlineConfig(small_sample=r) for r in ("prediction", "empirical")}
    passed = dict.fromkeys(rules, 0)
    trials = 1000
    for _ in range(trials):
        draws = rng.normal(80.0, 12.0, size=6)
        for rule, cfg in rules.items():
            d = NetworkDeadline(cfg)
            for x in draws[:5]:
                d.observe(aoi_ms=100.0 + x, edge_ms=100.0)
            passed[rule] += draws[5] > d.network_p95_ms
    assert passed["empirical"] / trials > 0.12
    assert passed["prediction"] / trials < 0.025
    d = NetworkDeadline(DeadlineConfig(small_sample="prediction", window=20))
    samples = rng.normal(80.0, 12.0, size=20)
    for x in samples:
        d.observe(aoi_ms=100.0 + x, edge_ms=100.0)
    assert d.network_p95_ms == pytest.approx(np.quantile(samples, 0.99))  # window full
    with pytest.raises(ConfigError):
        DeadlineConfig(small_sample="bayes")
