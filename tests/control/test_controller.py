import numpy as np
import pytest

from conductor.control.controller import Controller, ControllerConfig, affordable_predictions
from conductor.control.cost_model import PAPER_A10, CostProfile, LinearCost, fit_linear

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


def test_algorithm_1_by_hand():
    # rho = 2 -> M_hat(K) = 2K + max(0.2K, 2). D = 100.
    ctl = Controller(
        SYNTH, ControllerConfig(deadline_ms=100.0, initial_rho=2.0, initial_divergent_share=1.0)
    )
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
    ctl = Controller(flat, ControllerConfig(deadline_ms=100.0))
    assert ctl.plan(20, 19).k_cav == 12  # unlimited prediction: utility ties everywhere
    assert ctl.plan(4, 3).k_cav == 3  # capped by the CAVs available


def test_paper_a10_starts_at_k4_and_rho_adapts():
    ctl = Controller(PAPER_A10)
    assert ctl.plan(24, 23).k_cav == 4  # the authors' controller at 130 ms
    for _ in range(20):
        ctl.observe(contributors=5, tracks=50, divergent=20)  # a dense scene
    assert ctl.rho == pytest.approx(10.0)
    assert ctl.plan(24, 23).k_cav == 2  # tracking cost now leaves room for fewer CAVs


def test_modelled_budget_never_exceeded():
    rng = np.random.default_rng(0)
    ctl = Controller(PAPER_A10)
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
    ctl = Controller(SYNTH, ControllerConfig(deadline_ms=100.0))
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
    from conductor.core.errors import ConfigError

    with pytest.raises(ConfigError, match="malformed"):
        CostProfile.load(path)
