from dataclasses import replace

import numpy as np
import pytest

from conductor.control.controller import Controller, ControllerConfig, affordable_predictions
from conductor.control.cost_model import PAPER_A10, CostProfile, LinearCost, fit_linear
from conductor.core.errors import ConfigError

SYNTH = CostProfile(
    name="synthetic",
    hardware="test",
    filter=LinearCost(5.0, (0.0, 0.0)),
    fuse=LinearCost(10.0, (10.0,)),
    detect=LinearCost(10.0),
    track=LinearCost(0.0, (1.0,)),
    predict=LinearCost(10.0, (2.0,)),
    overhead=LinearCost(5.0),
)


def paper(**fields) -> ControllerConfig:
    """Algorithm 1 exactly as the paper writes it (M̂ = ρ̄K, U = fresh predictions)."""
    return ControllerConfig(
        m_estimate="paper", utility="paper", deadline_mode="fixed", refit="fuse", **fields
    )


def test_algorithm_1_by_hand():
    # rho = 2 -> M_hat(K) = 2K + max(0.2K, 2). D = 100.
    ctl = Controller(SYNTH, paper(deadline_ms=100.0, initial_rho=2.0, initial_divergent_share=1.0))
    plan = ctl.plan(n_agents=13, n_cav_available=12)
    by_k = {k: (c, u) for k, c, u in plan.candidates}
    # K_cav=2: M_hat(3)=8 -> C = 5 + 30 + 10 + 8 + 5 = 58; B = 42 -> n = 16; U = min(16, 8) = 8
    assert by_k[2][0] == pytest.approx(58.0) and by_k[2][1] == pytest.approx(8.0)
    # K_cav=4: M_hat(5)=12 -> C = 5 + 50 + 10 + 12 + 5 = 82; B = 18 -> n = 4; U = 4
    assert by_k[4][0] == pytest.approx(82.0) and by_k[4][1] == pytest.approx(4.0)
    # K_cav=8: C = 5 + 90 + 10 + 20 + 5 = 130 > 100 -> skipped
    assert np.isnan(by_k[8][1])
    assert plan.k_cav == 2 and plan.budget_ms == pytest.approx(42.0)


def test_ties_go_to_the_larger_k():
    flat = CostProfile(
        "flat",
        "t",
        LinearCost(0, (0, 0)),
        LinearCost(1, (1,)),
        LinearCost(1),
        LinearCost(0, (0,)),
        LinearCost(0, (0,)),
        LinearCost(0),
    )
    ctl = Controller(flat, paper(deadline_ms=100.0))
    assert ctl.plan(20, 19).k_cav == 12  # unlimited prediction: utility ties everywhere
    assert ctl.plan(4, 3).k_cav == 3  # capped by the CAVs available


def test_paper_a10_starts_at_k4_and_rho_adapts():
    ctl = Controller(PAPER_A10, paper())
    assert ctl.plan(24, 23).k_cav == 4  # the authors' controller at 130 ms
    for _ in range(20):
        ctl.observe(contributors=5, tracks=50, divergent=20)  # a dense scene
    assert ctl.rho == pytest.approx(10.0)
    assert ctl.plan(24, 23).k_cav == 2  # tracking cost now leaves room for fewer CAVs


def test_fusion_refit_follows_the_measured_line():
    ctl = Controller(SYNTH, paper(deadline_ms=100.0))
    assert ctl.fuse_cost(4) == pytest.approx(50.0)  # the profile until there are 5 pairs
    for k in (0, 2, 4, 2, 0, 4):
        ctl.observe_fuse(k, 20.0 + 15.0 * k)  # this hardware: 20 + 15 K_cav
    assert ctl.fuse_cost(4) == pytest.approx(80.0)
    assert ctl.fuse_cost(8) == pytest.approx(140.0)
    ctl.observe_fuse(3, float("nan"))  # ignored
    assert ctl.fuse_cost(4) == pytest.approx(80.0)
    plan = ctl.plan(13, 12)
    by_k = {k: c for k, c, _ in plan.candidates}
    # K_cav=2 with rho=4: M_hat(3)=14 -> 5 + 50 + 10 + 14 + 5
    assert by_k[2] == pytest.approx(84.0)


def test_fusion_refit_with_one_k_shifts_the_profile_and_keeps_a_floor():
    ctl = Controller(SYNTH, paper())
    for ms in (60.0, 62.0, 64.0, 62.0, 62.0, 62.0):
        ctl.observe_fuse(4, ms)  # the profile says 50: +12 ms on average
    assert ctl.fuse_cost(8) == pytest.approx(102.0)
    fast = Controller(SYNTH, paper())
    for k in (0, 2, 4, 0, 2):
        fast.observe_fuse(k, 0.1)
    assert fast.fuse_cost(0) == pytest.approx(5.0)
    off = Controller(SYNTH, paper(fuse_refit=False))
    for k in (0, 2, 4, 0, 2):
        off.observe_fuse(k, 500.0)
    assert off.fuse_cost(4) == pytest.approx(50.0)


def test_tail_margins_hold_back_the_recent_overshoot():
    cfg = paper(deadline_ms=100.0, initial_rho=2.0, initial_divergent_share=1.0)
    ctl = Controller(SYNTH, cfg)
    assert ctl.plan(13, 12).k_cav == 2  # as in test_algorithm_1_by_hand
    for over in (0.0, 0.0, 5.0, 10.0, 30.0, 30.0, 30.0, 30.0, 30.0, 30.0):
        ctl.observe_costs(58.0, 58.0 + over, fresh=4, predict_ms=18.0 + over / 3)
    assert ctl.plan_margin_ms == pytest.approx(30.0)
    assert ctl.schedule_margin_ms == pytest.approx(10.0)
    plan = ctl.plan(13, 12)
    # K_cav=4 (C = 82) no longer fits; K_cav=2: C = 58, B = 100 - 58 - 30 = 12 -> n = 1;
    # K_cav=0: M_hat = 4, C = 34, B = 36 -> n = 13, U = min(13, 4) = 4: the best.
    by_k = {k: u for k, _, u in plan.candidates}
    assert np.isnan(by_k[4]) and by_k[2] == pytest.approx(1.0)
    assert plan.k_cav == 0 and plan.budget_ms == pytest.approx(36.0)
    # B_res = 100 - 60 - 10 = 30 -> 10 fresh predictions instead of 15.
    fresh = ctl.schedule(np.ones(20, bool), np.arange(20.0), measured_ms=60.0)
    assert fresh.sum() == 10
    exact = Controller(SYNTH, cfg)  # an exact or pessimistic model: no margin at all
    for _ in range(10):
        exact.observe_costs(58.0, 55.0, fresh=4, predict_ms=18.0)
    assert exact.plan_margin_ms == 0.0 and exact.schedule_margin_ms == 0.0
    off = Controller(SYNTH, replace(cfg, tail_quantile=None))
    for _ in range(10):
        off.observe_costs(58.0, 158.0, fresh=4, predict_ms=118.0)
    assert off.plan_margin_ms == 0.0


def test_modelled_budget_never_exceeded():
    rng = np.random.default_rng(0)
    ctl = Controller(PAPER_A10, paper())
    for _ in range(200):
        plan = ctl.plan(int(rng.integers(2, 33)), int(rng.integers(0, 32)))
        if plan.k_cav > 0:
            assert plan.estimated_ms + PAPER_A10.prediction_reserve_ms <= 130.0 + 1e-9
        measured = plan.estimated_ms * rng.uniform(0.8, 1.2)
        m = int(rng.integers(0, 80))
        fresh = ctl.schedule(np.ones(m, bool), rng.uniform(size=m), measured)
        n = int(fresh.sum())
        if n:
            assert measured + PAPER_A10.predict(n) <= 130.0 + 1e-9
        ctl.observe(plan.k_cav + 1, m, int(0.5 * m))


def test_schedule_is_greedy_by_risk():
    ctl = Controller(SYNTH, paper(deadline_ms=100.0))
    divergent = np.array([True, True, False, True, True])
    risk = np.array([0.1, 0.9, 5.0, 0.5, 0.0])
    fresh = ctl.schedule(divergent, risk, measured_ms=86.0)  # B = 14 -> 2 fresh
    assert fresh.tolist() == [False, True, False, True, False]
    assert affordable_predictions(SYNTH, 11.9) == 0


def test_fit_linear_recovers_a_line():
    x = np.arange(10.0)
    fit = fit_linear(x[:, None], 3.0 + 2.0 * x)
    assert fit.intercept == pytest.approx(3.0) and fit.slopes[0] == pytest.approx(2.0)
    assert fit.r2 == pytest.approx(1.0) and fit(4.0) == pytest.approx(11.0)


def test_profile_round_trip(tmp_path):
    path = tmp_path / "p.json"
    PAPER_A10.save(path)
    import dataclasses
    import json

    def as_json(p):
        return json.dumps(dataclasses.asdict(p), sort_keys=True)

    assert as_json(CostProfile.load(path)) == as_json(PAPER_A10)
    path.write_text('{"name": "x"}')

    with pytest.raises(ConfigError, match="malformed"):
        CostProfile.load(path)


def _evidence(new_objects):
    from conductor.control.selection import Contributions

    n = len(new_objects)
    return Contributions(np.arange(n), np.linspace(10, 1, n), np.array(new_objects, np.int64))


def test_joint_fuses_the_cavs_that_add_objects_and_no_more():
    cfg = ControllerConfig(deadline_ms=100.0, initial_divergent_share=1.0, object_weight=4.0)
    ctl = Controller(SYNTH, cfg)
    ctl.observe(contributors=1, tracks=4, divergent=4)
    # K_cav = 1 brings 3 objects, the next two nothing: ties go to the smaller K_cav.
    plan = ctl.plan(13, 12, _evidence([3, 0, 0]))
    assert plan.k_cav == 1 and plan.objects == 3
    assert [k for k, _, _ in plan.candidates] == [0, 1, 2, 3]  # capped by the gate's CAVs
    # Without evidence nothing is worth fusing: K_cav = 0 keeps the prediction budget.
    assert ctl.plan(13, 12).k_cav == 0


def test_joint_trades_objects_against_fresh_predictions():
    # SYNTH at D = 100 with 20 divergent tracks: K_cav = 0 buys 19 fresh predictions,
    # each added CAV costs 10 ms + its tracks (K_cav 1..4: 12, 6, 1, 0 predictions).
    ev = _evidence([3, 2, 1, 1, 1])
    chosen = {}
    for weight in (1.0, 3.0, 4.0):
        cfg = ControllerConfig(deadline_ms=100.0, initial_divergent_share=1.0)
        ctl = Controller(SYNTH, replace(cfg, object_weight=weight))
        ctl.observe(contributors=1, tracks=20, divergent=20)
        chosen[weight] = ctl.plan(13, 12, ev).k_cav
    # 1: no object pays for the predictions it costs; 3: K_cav 1, 2 and 4 tie at 21, the
    # smallest wins; 4: K_cav = 4 (utility 28), the fifth CAV overruns D.
    assert chosen == {1.0: 0, 3.0: 1, 4.0: 4}


def test_repeated_views_break_the_tie_toward_more_cavs_only_when_valued():
    from conductor.control.selection import Contributions

    # Three CAVs: the first brings 2 objects, the next two see them again.
    repeats = np.zeros((3, 3), np.int64)
    repeats[1, 1] = 2  # pick 2: both objects for the second time
    repeats[2, 2] = 2  # pick 3: for the third time
    ev = Contributions(np.arange(3), np.array([5.0, 0.0, 0.0]), np.array([2, 0, 0]), repeats)
    chosen = {}
    for decay in (0.0, 0.5):
        cfg = ControllerConfig(deadline_ms=100.0, object_weight=4.0, view_decay=decay)
        ctl = Controller(SYNTH, cfg)
        ctl.observe(contributors=1, tracks=2, divergent=0)
        chosen[decay] = ctl.plan(13, 12, ev).k_cav
    # 0: the repeats add nothing, the tie goes to K_cav = 1; 0.5: 2·0.5 + 2·0.25 more.
    assert chosen == {0.0: 1, 0.5: 3}
    with pytest.raises(ConfigError, match="view_decay"):
        ControllerConfig(view_decay=1.0)


def test_the_union_estimate_keeps_k_feasible_where_rho_k_does_not():
    track_heavy = replace(SYNTH, track=LinearCost(0.0, (0.5,)))
    for cfg, want in ((paper(deadline_ms=130.0), 0), (ControllerConfig(deadline_ms=130.0), 4)):
        ctl = Controller(track_heavy, cfg)
        ctl.observe(contributors=1, tracks=60, divergent=0)  # the RSU alone: 60 tracks
        plan = ctl.plan(13, 12, _evidence([2, 2, 1, 1, 0]))
        assert plan.k_cav == want
        # ρ̄K: 5 contributors × 60 = 330 tracks; the union: 60 + 6 new objects
        assert plan.m_hat_paper == pytest.approx(60.0 * (want + 1) * 1.1)
        assert plan.m_hat_union == pytest.approx(60.0 + [0, 2, 4, 5, 6][want])


def test_controller_config_rejects_unknown_variants():

    with pytest.raises(ConfigError, match="m_estimate"):
        ControllerConfig(m_estimate="guess")
    with pytest.raises(ConfigError, match="utility"):
        ControllerConfig(utility="max-k")


def test_no_plan_affords_more_cavs_than_the_bound_its_order_is_cut_at():
    # SYNTH at D = 100: 30 ms + 10 ms per CAV + 1 ms per track; with no tracks at most 7
    for tracks in (0, 20, 40):
        ctl = Controller(SYNTH, ControllerConfig(deadline_ms=100.0, object_weight=50.0))
        ctl.observe(contributors=1, tracks=tracks, divergent=0)
        bound = ctl.affordable_k(13, 12)
        assert bound == 7
        ev = _evidence([1] * 12)
        full = ctl.plan(13, 12, ev)
        cut = ctl.plan(13, 12, _evidence([1] * bound))
        assert full.k_cav <= bound and cut.k_cav == full.k_cav
        # M̂ = tracks + K_cav new objects + a slack of 2: 32 + tracks + 11 ms per CAV
        assert full.k_cav == (100 - 32 - tracks) // 11


def test_the_k_search_pays_for_its_own_orders():
    # SYNTH at D = 100: K_cav = 1 costs 5 + 20 + 10 + M̂ + 5 ms. With 16 orders of 4
    # picks, at 1 ms per order and 0.25 ms per pick (+ 4), the search itself takes
    # 4 + 16 + 16 = 36 ms out of the same budget.
    searching = replace(SYNTH, plan=LinearCost(4.0, (1.0, 0.25)))
    cfg = ControllerConfig(deadline_ms=100.0, initial_divergent_share=1.0, age_pricing=False)
    free, paid = Controller(SYNTH, cfg), Controller(searching, cfg)
    ev = _evidence([3, 2, 1, 1])
    one = free.plan_orders(13, 12, [(float("inf"), ev)])
    many = paid.plan_orders(13, 12, [(float("inf"), ev)] * 16)
    cost = {k: c for k, c, _ in one.candidates}
    assert {k: c for k, c, _ in many.candidates}[1] == pytest.approx(cost[1] + 36.0)
    assert many.budget_ms == pytest.approx(100.0 - cost[many.k_cav] - 36.0)
    assert many.k_cav < one.k_cav  # less room: fewer CAVs
    # The modelled filter stage carries it; a profile without the term (paper-a10, or one
    # written before it existed) charges nothing.
    assert paid.orders == 16 and paid.picks == 16 * 4
    assert searching.stage_timings(13, 0, 1, 10, 0, 16, 64).filter == pytest.approx(41.0)
    assert searching.stage_timings(13, 0, 1, 10, 0).filter == pytest.approx(5.0)
    assert PAPER_A10.plan_ms(16) == 0.0


def test_a_profile_without_a_plan_term_loads_with_none(tmp_path):
    import dataclasses
    import json

    path = tmp_path / "old.json"
    data = json.loads(json.dumps(dataclasses.asdict(PAPER_A10)))
    del data["plan"]
    path.write_text(json.dumps(data))
    assert CostProfile.load(path).plan_ms(16) == 0.0
    data["plan"] = {"intercept": 1.0, "slopes": [0.5]}
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="plan needs 2 slopes"):
        CostProfile.load(path)
