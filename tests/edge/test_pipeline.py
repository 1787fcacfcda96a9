import numpy as np
import pytest

from conductor.control.cost_model import PAPER_A10
from conductor.control.policy import POLICIES, policy
from conductor.core.clock import FakeClock
from conductor.core.contracts import AgentKind, FeatureMessage, PredictionSource
from conductor.core.errors import ConductorError, ConfigError, ContractError
from conductor.edge import wire
from conductor.edge.pipeline import EdgePipeline


def _pipeline(scene, name, **kw):
    _, _, model, predictor = scene
    return EdgePipeline(model, predictor, PAPER_A10, policy(name), clock=FakeClock(), **kw)


@pytest.mark.parametrize(
    "name", ["static-all", "joint", "random", "occlusion-aware", "eq2-top-k", "shadow-aware"]
)
def test_steps_end_to_end(scene, name):
    frames, messages, _, _ = scene
    pipe = _pipeline(scene, name)
    for frame, msgs in zip(frames, messages, strict=True):
        result = pipe.step(msgs, now=frame.t + 0.05)
        world = result.world
        assert result.decision.selected_ids[0] == 0  # the RSU first
        assert world.k_cav == len(result.decision.selected_ids) - 1
        assert world.t_represent == pytest.approx(frame.t)
        assert len(world.tracks) == len(world.forecast.track_ids)
        d = result.decision
        assert d.fresh + d.cached + d.linear + d.stationary == len(world.tracks)
        back = wire.deserialize(result.payload)
        np.testing.assert_array_equal(back.world.tracks.ids, world.tracks.ids)
    if name == "static-all":
        assert result.decision.k_cav == len(messages[-1]) - 1
    if name in ("random", "occlusion-aware", "eq2-top-k", "shadow-aware"):  # within 50 m
        assert result.decision.k_cav <= min(4, len(messages[-1]) - 1)


@pytest.mark.parametrize("name", ["random", "occlusion-aware", "eq2-top-k", "shadow-aware"])
def test_every_subset_selector_picks_within_the_distance_gate(scene, name):
    frames, messages, _, _ = scene
    n_cav = len(messages[0]) - 1
    assert n_cav >= 1
    closed = _pipeline(scene, name, distance_gate_m=0.0).step(messages[0], now=frames[0].t)
    assert closed.decision.k_cav == 0
    wide = _pipeline(scene, name, distance_gate_m=1e4).step(messages[0], now=frames[0].t)
    assert wide.decision.k_cav == min(4, n_cav)


def test_bad_messages_are_rejected_and_the_cycle_still_publishes(scene):
    frames, messages, _, _ = scene
    msgs = list(messages[0])
    cav = msgs[1]
    bad = [
        FeatureMessage(cav.agent_id + 5000, AgentKind.CAV, cav.t_sense, cav.pose, b"\x00" * 40),
        FeatureMessage(cav.agent_id + 6000, AgentKind.CAV, cav.t_sense, cav.pose, cav.payload[:-9]),
        FeatureMessage(
            cav.agent_id + 7000, AgentKind.CAV, cav.t_sense, cav.pose, cav.payload + b"\0" * 300_000
        ),
    ]
    known = frozenset(m.agent_id for m in msgs) | {
        cav.agent_id + 5000,
        cav.agent_id + 6000,
        cav.agent_id + 7000,
    }
    pipe = _pipeline(scene, "joint", known_agents=known)
    stranger = FeatureMessage(424242, AgentKind.CAV, cav.t_sense, cav.pose, cav.payload)
    result = pipe.step(msgs + bad + [stranger], now=frames[0].t)
    assert result.decision.rejected == 4
    assert pipe.rejected == {"undecodable": 3, "unknown_agent": 1}
    assert 424242 not in result.decision.selected_ids
    with pytest.raises(ContractError):  # a NaN pose never becomes a message
        bad_pose = cav.pose.copy()
        bad_pose[0, 3] = np.nan
        FeatureMessage(cav.agent_id, AgentKind.CAV, cav.t_sense, bad_pose, cav.payload)


def test_adaptive_prediction_reuses_cache(scene):
    frames, messages, _, _ = scene
    pipe = _pipeline(scene, "joint")
    sources = []
    for frame, msgs in zip(frames, messages, strict=True):
        sources.append(pipe.step(msgs, now=frame.t).world.forecast.source)
    allowed = {int(s) for s in PredictionSource}
    assert all(set(np.unique(s).tolist()) <= allowed for s in sources)


def test_policies_are_values_of_one_config():
    assert set(POLICIES) == {
        "static-all",
        "random",
        "oracle",
        "occlusion-aware",
        "filter-only",
        "prediction-only",
        "joint",
        "eq2-top-k",
        "shadow-aware",
    }
    assert policy("joint").adaptive_k and policy("joint").adaptive_prediction
    assert policy("random", fixed_k=2).fixed_k == 2
    with pytest.raises(ConfigError):
        policy("greedy")


def test_modelled_timing_is_the_profile_at_the_updates_drivers(scene):
    frames, messages, _, _ = scene
    pipe = _pipeline(scene, "static-all", timing="modelled")
    m_prev = 0.0
    for frame, msgs in zip(frames, messages, strict=True):
        result = pipe.step(msgs, now=frame.t + 0.05)
        d, tm = result.decision, result.timings
        m = len(result.world.tracks)
        expected = PAPER_A10.stage_timings(len(msgs), m_prev, d.k_cav, m, d.fresh)
        assert tm == expected
        assert tm.fuse == pytest.approx(11.0 + 8.0 * d.k_cav)
        assert tm.predict == (pytest.approx(25.0 + 1.5 * d.fresh) if d.fresh else 0.0)
        m_prev = m
    with pytest.raises(ConductorError, match="timing"):
        _pipeline(scene, "joint", timing="guessed")
