from dataclasses import replace

import numpy as np
import pytest

from conductor.control.cost_model import PAPER_A10
from conductor.control.policy import POLICIES, policy
from conductor.core.clock import FakeClock
from conductor.core.contracts import AgentKind, FeatureMessage, Forecast, PredictionSource, Tracks
from conductor.core.errors import ConductorError, ConfigError, ContractError
from conductor.edge import wire
from conductor.edge.admission import AdmissionConfig
from conductor.edge.pipeline import EdgePipeline
from conductor.prediction import simple
from conductor.tracking.tracker import TrackHistory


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
    pipe = _pipeline(scene, "joint", admission_config=AdmissionConfig(known_agents=known))
    stranger = FeatureMessage(424242, AgentKind.CAV, cav.t_sense, cav.pose, cav.payload)
    result = pipe.step(msgs + bad + [stranger], now=frames[0].t)
    assert result.decision.rejected == 4
    assert pipe.rejected == {"undecodable": 3, "unknown_agent": 1}
    assert 424242 not in result.decision.selected_ids
    with pytest.raises(ContractError):  # a NaN pose never becomes a message
        bad_pose = cav.pose.copy()
        bad_pose[0, 3] = np.nan
        FeatureMessage(cav.agent_id, AgentKind.CAV, cav.t_sense, bad_pose, cav.payload)


class _ConstantVelocityPredictor:
    """A predictor that is always right about tracks moving at constant velocity."""

    def predict(self, tracks, states, valid, rows, t):
        cv = simple.constant_velocity(tracks, t)
        traj = np.repeat(cv.trajectories[rows][:, :1], 6, axis=1)
        probs = np.zeros((len(rows), 6), np.float32)
        probs[:, 0] = 1.0
        source = np.zeros(len(rows), np.int8)
        return Forecast(tracks.ids[rows], traj, probs, source, t, cv.dt)


class _ScriptedTracker:
    """Two cars driving east at 10 m/s, whatever is detected."""

    def update(self, detections, t):
        x = np.array([-20.0, 5.0]) + 10.0 * t
        boxes = np.column_stack(
            [x, [3.0, -3.0], [0.8] * 2, [4.5] * 2, [1.9] * 2, [1.6] * 2, [0] * 2]
        )
        return Tracks(
            np.array([7, 9], np.int64),
            boxes.astype(np.float32),
            np.tile(np.float32([10.0, 0.0, 0.0]), (2, 1)),
            np.full(2, 0.1, np.float32),
            np.full(2, 5, np.int32),
            np.full(2, 5, np.int32),
            np.full(2, t, np.float64),
        )

    def history(self, ids):
        h = np.zeros((len(ids), 11))
        return TrackHistory(h, h, h, h, h, np.ones((len(ids), 11), bool))


def test_adaptive_prediction_reuses_the_cache_until_its_entries_are_too_old(scene):
    frames, messages, model, _ = scene
    pipe = EdgePipeline(
        model, _ConstantVelocityPredictor(), PAPER_A10, policy("joint"), clock=FakeClock()
    )
    pipe.tracker = _ScriptedTracker()
    msgs = messages[0][:1]  # the RSU alone: what it detects does not matter here
    rsu = msgs[0]
    sources, worlds = [], []
    for k in range(13):
        t = 0.1 * k
        step_msgs = [replace(rsu, t_sense=t)]
        result = pipe.step(step_msgs, now=t + 0.1)
        sources.append(result.world.forecast.source.tolist())
        worlds.append(result.world)
    fresh, cached = int(PredictionSource.FRESH), int(PredictionSource.CACHED)
    assert sources[0] == [fresh, fresh]  # no cache yet: both divergent, both predicted
    # The forecasts stay right, so they are reused, shifted to each update's time ...
    assert all(s == [cached, cached] for s in sources[1:11])
    np.testing.assert_allclose(
        worlds[3].forecast.trajectories[:, 0, :-3], worlds[0].forecast.trajectories[:, 0, 3:]
    )
    # ... for the maximum cache age (10 updates), then refreshed and reused again.
    assert sources[11] == [fresh, fresh] and sources[12] == [cached, cached]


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
        "filter-only-paper",
        "joint-paper",
    }
    assert policy("joint").adaptive_k and policy("joint").adaptive_prediction
    assert policy("joint").controller == "v2" and policy("joint-paper").controller == "paper"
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


def test_the_k_search_is_charged_to_the_filter_of_the_updates_that_plan(scene):
    from dataclasses import replace as with_

    from conductor.control.cost_model import LinearCost

    _, _, model, predictor = scene
    frames, messages, _, _ = scene
    searching = with_(PAPER_A10, plan=LinearCost(2.0, (10.0, 1.0)))
    for name in ("joint", "occlusion-aware"):
        pipe = EdgePipeline(
            model, predictor, searching, policy(name), clock=FakeClock(), timing="modelled"
        )
        m_prev = 0.0
        for frame, msgs in zip(frames, messages, strict=True):
            result = pipe.step(msgs, now=frame.t + 0.05)
            orders, picks = pipe.controller.orders, pipe.controller.picks
            plain = PAPER_A10.filter(len(msgs), m_prev)
            if name == "joint":  # one order per age limit (one: the ideal scene is synchronised)
                assert orders == 1 and 0 <= picks <= len(msgs) - 1
                expected = plain + 2.0 + 10.0 * orders + 1.0 * picks
                assert result.timings.filter == pytest.approx(expected)
            else:  # a fixed K_cav never searches, and never pays for it
                assert orders == picks == 0 and result.timings.filter == pytest.approx(plain)
            m_prev = len(result.world.tracks)


def test_step_builds_no_autograd_graph(scene):
    import torch

    frames, messages, model, _ = scene
    pipe = _pipeline(scene, "static-all")
    seen = []
    fuse = model.fuse_decoded

    def spy(*args, **kwargs):
        out = fuse(*args, **kwargs)
        seen.append((torch.is_inference_mode_enabled(), out.requires_grad, out.grad_fn))
        return out

    pipe.perception.fuse_decoded = spy  # type: ignore[method-assign]
    try:
        pipe.step(messages[0], now=frames[0].t + 0.1)
    finally:
        del pipe.perception.fuse_decoded
    assert seen and all(s == (True, False, None) for s in seen)
    # Called on its own, outside any step, fusion builds no graph either.
    decoded = [model.decode(m.payload) for m in messages[0]]
    fused = model.fuse_decoded(decoded, [m.pose for m in messages[0]], messages[0][0].pose)
    assert fused.grad_fn is None and not fused.requires_grad


def test_a_late_fusion_update_tracks_and_predicts_merged_boxes_with_the_same_stages(scene):
    """Object-level boxes of two agents: after min_hits updates a moving car is a
    track with a fresh forecast; the world model lists the merged agents; only the
    stages that ran carry a (modelled) time; older boxes are a TimeOrderError."""
    from conductor.core.contracts import Detections
    from conductor.core.errors import TimeOrderError

    pipe = _pipeline(scene, "static-all", timing="modelled")
    box = np.array([[10.0, 5.0, 0.8, 4.6, 1.9, 1.5, 0.0]], np.float32)
    for k in range(5):
        t = 0.1 * k
        moved = box.copy()
        moved[0, 0] += 8.0 * t
        det = Detections(moved, np.array([0.9], np.float32), np.zeros(1, np.int8), t)
        result = pipe.step_merged(det, now=t + 0.05, merged_ids=[0, 7])
    world = result.world
    assert len(world.tracks) == 1 and world.tracks.velocities[0, 0] > 4.0
    assert result.decision.fresh == 1 and world.forecast.source[0] == PredictionSource.FRESH
    assert world.selected_ids.tolist() == [0, 7] and world.k_cav == 1
    tm = result.timings
    assert tm.fuse == tm.detect == tm.filter == tm.decode == 0.0
    assert tm.track > 0 and tm.predict > 0
    back = wire.deserialize(result.payload)
    np.testing.assert_array_equal(back.world.tracks.ids, world.tracks.ids)
    stale = Detections(box, np.array([0.9], np.float32), np.zeros(1, np.int8), 0.2)
    with pytest.raises(TimeOrderError):
        pipe.step_merged(stale, now=0.3, merged_ids=[0])


def test_joint_pays_each_cavs_sense_age_and_fuses_the_young_ones(scene):
    """CAVs that sensed 100 ms before the RSU cost 100 ms of AoI: with age pricing Joint
    leaves them out where they do not fit, without it it fuses them and the update
    reports the age they added."""
    from conductor.control.controller import ControllerConfig
    from conductor.control.selectors import SelectorParams

    frames, messages, model, predictor = scene
    frame, msgs = frames[-1], list(messages[-1])
    assert len(msgs) >= 4
    # the untrained model's faint evidence counts, everywhere is blind to the RSU
    params = SelectorParams(
        selection_confidence=0.01, rsu_blind_threshold=1.0, object_rsu_threshold=1.0
    )

    def run(ages_ms, pricing=True):
        aged = [msgs[0]] + [
            replace(m, t_sense=m.t_sense - a / 1e3) for m, a in zip(msgs[1:], ages_ms, strict=True)
        ]
        pipe = EdgePipeline(
            model, predictor, PAPER_A10, policy("joint"), clock=FakeClock(), timing="modelled",
            distance_gate_m=1e4, selector_params=params,
            controller_config=ControllerConfig(age_pricing=pricing),
        )  # fmt: skip
        return pipe.step(aged, now=frame.t + 0.1).decision

    n = len(msgs) - 1
    fresh = run([0.0] * n)
    assert fresh.k_cav >= 2 and fresh.age_ms == 0.0
    old = run([100.0] * n)  # 100 ms + the cheapest CAV's compute overrun D = 130 ms
    assert old.k_cav == 0 and old.age_ms == 0.0
    unpriced = run([100.0] * n, pricing=False)
    assert unpriced.k_cav == fresh.k_cav and unpriced.age_ms == pytest.approx(100.0)
    # Two young CAVs, the rest old: only young ones are fused.
    mixed_ages = [0.0, 0.0] + [100.0] * (n - 2)
    mixed = run(mixed_ages)
    young = {int(msgs[1].agent_id), int(msgs[2].agent_id)}
    assert 1 <= mixed.k_cav <= 2 and set(mixed.selected_ids[1:]) <= young
    assert mixed.age_ms == 0.0


def test_the_update_refines_with_the_boxes_of_the_contributors_it_fused(scene, monkeypatch):
    frames, messages, model, _ = scene
    pipe = _pipeline(scene, "random")  # a subset: the refinement must see only the fused
    calls = []
    real = type(model).refined

    def spy(self, detections, decoded, poses, t_senses):
        calls.append(([p.copy() for p in poses], list(t_senses)))
        return real(self, detections, decoded, poses, t_senses)

    monkeypatch.setattr(type(model), "refined", spy)
    result = pipe.step(messages[0], now=frames[0].t + 0.05)
    assert len(calls) == 1
    by_id = {m.agent_id: m for m in messages[0]}
    fused = [by_id[i] for i in result.decision.selected_ids]
    poses, t_senses = calls[0]
    assert len(poses) == len(fused)
    for got, want in zip(poses, fused, strict=True):
        np.testing.assert_array_equal(got, want.pose)
    # each message's own sense time: the added objects' duplicate gate grows with its age
    assert t_senses == [m.t_sense for m in fused]


def test_a_range_filter_keeps_the_detections_along_and_across_the_anchors_heading():
    from conductor.core.contracts import Detections
    from conductor.core.geometry import pose_matrix
    from conductor.edge.pipeline import within_range

    pose = pose_matrix(10.0, 5.0, 0.0, np.pi / 2)  # the anchor at (10, 5) facing +y
    centres = [(10.0, 100.0), (10.0, 160.0), (40.0, 5.0), (60.0, 5.0), (-20.0, -80.0)]
    boxes = np.array([[x, y, 0.8, 4.5, 1.9, 1.6, 0.0] for x, y in centres], np.float32)
    dets = Detections(boxes, np.full(5, 0.6, np.float32), np.zeros(5, np.int8), 1.0)
    kept = within_range(dets, pose, (140.8, 38.4))
    # kept: 95 m ahead; 30 m to its right; 85 m behind, 30 m to its left.
    # dropped: 155 m ahead; 50 m to its right
    np.testing.assert_array_equal(kept.boxes[:, :2], boxes[[0, 2, 4], :2])
    assert kept.t_sense == 1.0 and within_range(dets, pose, (500.0, 500.0)) is dets


def test_the_range_filter_drops_far_fused_detections_before_tracking(scene):
    frames, messages, _, _ = scene
    rsu = messages[0][0].pose
    yaw = np.arctan2(rsu[1, 0], rsu[0, 0])

    def frame_of(dets):
        rel = dets.boxes[:, :2] - rsu[:2, 3]
        along = np.cos(yaw) * rel[:, 0] + np.sin(yaw) * rel[:, 1]
        return along, -np.sin(yaw) * rel[:, 0] + np.cos(yaw) * rel[:, 1]

    a = _pipeline(scene, "static-all").step(messages[0], now=frames[0].t + 0.05)
    reach = (float(np.median(np.abs(frame_of(a.detections)[0]))), 1e3)
    narrow = _pipeline(scene, "static-all", detection_range_m=reach)
    b = narrow.step(messages[0], now=frames[0].t + 0.05)
    assert 0 < len(b.detections) < len(a.detections)
    along, across = frame_of(b.detections)
    assert np.all(np.abs(along) <= reach[0])
    kept = {tuple(x) for x in b.detections.boxes.tolist()}
    assert kept <= {tuple(x) for x in a.detections.boxes.tolist()}  # a subset, unmoved
