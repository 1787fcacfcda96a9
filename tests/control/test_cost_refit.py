import numpy as np
import pytest

from conductor.control.controller import Controller, ControllerConfig
from conductor.control.cost_model import CostProfile, LinearCost
from conductor.control.cost_refit import StageScales
from conductor.core.contracts import StageTimings
from conductor.edge.timer import Load, ModelledTimer, Slowdown

PROFILE = CostProfile(
    "synthetic",
    "test",
    LinearCost(5.0, (0.1, 0.0)),
    LinearCost(10.0, (10.0,)),
    LinearCost(10.0),
    LinearCost(0.0, (0.5,)),
    LinearCost(10.0, (2.0,)),
    LinearCost(5.0),
)


def test_a_slowdown_is_absorbed_within_a_few_updates():
    s = StageScales(forgetting=0.7)
    rng = np.random.default_rng(0)
    errors = []
    for u in range(60):
        factor = 1.5 if u >= 20 else 1.0
        noise = rng.uniform(0.95, 1.05)
        s.observe({"detect": 10.0}, {"detect": 10.0 * factor * noise})
        errors.append(abs(s.scale("detect") - factor) / factor)
    assert max(errors[10:20]) < 0.1  # settled before the slowdown
    assert max(errors[30:]) < 0.1  # and again within 10 updates after it
    assert errors[20] > 0.1  # the first slowed update is a surprise
    assert s.scale("fuse") == 1.0  # never observed: the profile as it is


def test_terms_the_profile_calls_free_or_nan_are_not_rescaled():
    s = StageScales()
    s.observe({"predict": 0.0, "track": float("nan")}, {"predict": 5.0, "track": 9.0})
    assert s.scale("predict") == 1.0 and s.scale("track") == 1.0


def test_the_modelled_timer_slows_down_from_the_given_update():
    timer = ModelledTimer(PROFILE, Slowdown(from_update=2, factor=1.5))
    load = Load(n_agents=10, m_prev=20, k_cav=2, tracks=20, fresh=4)
    totals = []
    for _ in range(4):
        timer.begin()
        totals.append(timer.timings(load).total)
    assert totals[0] == totals[1] and totals[2] == pytest.approx(1.5 * totals[0])


def test_the_controller_plans_with_the_refit_every_stage():
    ctl = Controller(PROFILE, ControllerConfig(deadline_ms=130.0))
    before = ctl.pre_prediction(10, 2, 20.0)
    counts = {"fresh": 4, "divergent": 4}
    for _ in range(15):  # every stage now runs 1.5x the profile
        t = PROFILE.stage_timings(10, ctl.m_prev, 2, 20, 4)
        slow = StageTimings(**{k: 1.5 * v for k, v in t.__dict__.items()})
        ctl.observe_update(2, 20, counts, slow, float("nan"), float("nan"), n_agents=10)
    assert ctl.pre_prediction(10, 2, 20.0) == pytest.approx(1.5 * before, rel=0.01)
    assert ctl.predict_cost(4) == pytest.approx(1.5 * PROFILE.predict(4), rel=0.01)
    assert ctl.affordable(1.5 * PROFILE.predict(10) + 0.01) == 10
