"""Hostile messages through the real step: each is rejected by reason, counted, and the
next honest cycle is exactly what it would have been without it."""

import zlib
from dataclasses import replace

import numpy as np
import pytest

from conductor.control.cost_model import PAPER_A10
from conductor.control.policy import policy
from conductor.core.clock import FakeClock
from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.errors import ConfigError, TimeOrderError
from conductor.edge.admission import Admission, AdmissionConfig, NoAnchorError
from conductor.edge.pipeline import EdgePipeline
from conductor.perception import codec


def _pipeline(scene, name="static-all"):
    _, _, model, predictor = scene
    return EdgePipeline(
        model, predictor, PAPER_A10, policy(name), clock=FakeClock(), timing="modelled"
    )


def _bomb(model) -> bytes:
    limits = model.config.codec_limits
    body = zlib.compress(bytes(limits.psm_bytes + 5_000_000), 9)
    header = codec._HEADER.pack(
        codec.MAGIC, codec.VERSION, limits.channels, limits.anchors, limits.side, limits.side,
        0, 0, zlib.crc32(body),
    )  # fmt: skip
    return header + body


def _hostile(frame_msgs, previous_msgs, model):
    """Messages an attacker or a broken network adds to one cycle (none admissible)."""
    rsu, cav = frame_msgs[0], frame_msgs[1]
    t = rsu.t_sense
    return [
        replace(rsu, agent_id=cav.agent_id + 9000),  # claims the RSU role from a CAV id
        replace(cav, agent_id=rsu.agent_id),  # the RSU's id without the RSU kind
        replace(cav, t_sense=t + 1e6),  # from the far future
        replace(cav, agent_id=cav.agent_id + 9001, t_sense=1e300),
        replace(cav, agent_id=cav.agent_id + 9002, t_sense=t - 30.0),  # stale
        replace(cav, agent_id=cav.agent_id + 9003, payload=_bomb(model)),
        replace(cav, agent_id=cav.agent_id + 9004, payload=cav.payload + b"tail"),
        replace(cav, agent_id=cav.agent_id + 9005),  # sent twice: both copies rejected
        replace(cav, agent_id=cav.agent_id + 9005),
        *(replace(m, agent_id=m.agent_id + 7000) for m in previous_msgs[1:2]),  # late
    ]


def test_hostile_messages_leave_the_honest_run_untouched(scene):
    frames, messages, model, _ = scene
    honest, attacked = _pipeline(scene), _pipeline(scene)
    prev = messages[0]
    for k, (frame, msgs) in enumerate(zip(frames, messages, strict=True)):
        now = frame.t + 0.1
        hostile = _hostile(msgs, prev, model) if k else []
        # A cycle of hostile messages alone publishes nothing and changes nothing ...
        if k:
            with pytest.raises(NoAnchorError):
                attacked.step(hostile, now)
            with pytest.raises(TimeOrderError):
                attacked.step(msgs, now - 10.0)  # the cycle clock going backwards
            with pytest.raises(TimeOrderError):
                attacked.step(msgs, float("nan"))
        # ... and mixed into an honest cycle, every one is rejected.
        a = honest.step(msgs, now)
        b = attacked.step(list(msgs) + hostile, now)
        assert b.decision.selected_ids == a.decision.selected_ids
        np.testing.assert_array_equal(b.world.tracks.ids, a.world.tracks.ids)
        np.testing.assert_array_equal(b.world.tracks.boxes, a.world.tracks.boxes)
        np.testing.assert_array_equal(b.world.forecast.trajectories, a.world.forecast.trajectories)
        assert b.timings == a.timings
        assert b.world.t_represent == a.world.t_represent
        assert b.decision.rejected == len(hostile)
        prev = msgs
    n = len(frames) - 1
    assert attacked.rejected == {
        # the false RSU twice per cycle (alone and mixed in), and so on
        "false_rsu": 4 * n,
        "future": 4 * n,
        "stale": 2 * n,
        "undecodable": 4 * n,
        "duplicate_agent": 4 * n,
        "late": 2 * n,
    }
    assert honest.rejected == {}


def test_a_box_its_senders_psm_does_not_support_is_left_out_and_nothing_else(scene):
    """A CAV's message re-sent with a forged box 1 m from a fused detection, more
    confident than the sender's PSM anywhere near: fused exactly as the message without
    it, the box counted; with the check off, the forged box moves the fused boxes."""
    import copy

    from conductor.core.geometry import invert_pose, transform_boxes
    from conductor.perception.grid import ground_aligned

    frames, messages, model, predictor = scene
    frame, msgs = frames[0], messages[0]
    cav = msgs[1]
    dec = model.decode(cav.payload)
    assert len(dec.boxes) and float(dec.boxes[:, 7].max()) < 0.98

    def resent(boxes):
        payload = codec.encode(dec.features, dec.psm, model.config.codec, boxes)
        return [msgs[0], replace(cav, payload=payload), *msgs[2:]]

    kept = dec.boxes[:-1]  # room for one more box within the edge's max_boxes
    now = frame.t + 0.1
    a, b = _pipeline(scene), _pipeline(scene)
    ra = a.step(resent(kept), now)
    # beside the first fused detection, in the CAV's grid frame
    target = transform_boxes(invert_pose(ground_aligned(cav.pose)), ra.detections.boxes[:1])
    forged = np.zeros((1, codec.BOX_FIELDS), np.float32)
    forged[0, :7] = target[0]
    forged[0, 0] += 1.0
    forged[0, 7] = 0.99
    with_forged = resent(np.vstack([kept, forged]))
    rb = b.step(with_forged, now)
    assert b.admission.unsupported_boxes == 1 and a.admission.unsupported_boxes == 0
    assert b.rejected == {}  # the message itself is fused
    np.testing.assert_array_equal(rb.detections.boxes, ra.detections.boxes)
    np.testing.assert_array_equal(rb.detections.scores, ra.detections.scores)
    unchecked = copy.deepcopy(model)
    unchecked.config = replace(model.config, box_support_m=None)
    c = EdgePipeline(
        unchecked, predictor, PAPER_A10, policy("static-all"), clock=FakeClock(),
        timing="modelled",
    )  # fmt: skip
    rc = c.step(with_forged, now)
    assert c.admission.unsupported_boxes == 0
    assert not np.array_equal(rc.detections.boxes, ra.detections.boxes)


def test_a_late_packet_never_moves_the_represent_time_backwards(scene):
    frames, messages, _, _ = scene
    pipe = _pipeline(scene)
    first = pipe.step(messages[1], frames[1].t + 0.1)
    # Next cycle: the RSU's new message and one CAV's packet from two frames ago,
    # still inside max_age but older than the update already published.
    late = replace(messages[0][1], agent_id=messages[0][1].agent_id + 100)
    second = pipe.step([*messages[2], late], frames[2].t + 0.1)
    assert second.world.t_represent > first.world.t_represent
    assert pipe.rejected == {"late": 1}


def test_the_rsu_is_the_configured_id_not_a_claim(scene):
    frames, messages, model, predictor = scene
    rsu = messages[0][0]
    pipe = EdgePipeline(
        model,
        predictor,
        PAPER_A10,
        policy("static-all"),
        clock=FakeClock(),
        admission_config=AdmissionConfig(rsu_id=77),
    )
    with pytest.raises(NoAnchorError):
        pipe.step(messages[0], frames[0].t + 0.1)  # id 0 claims a role it does not hold
    result = pipe.step([replace(rsu, agent_id=77), *messages[0][1:]], frames[0].t + 0.1)
    assert result.decision.selected_ids[0] == 77
    assert pipe.rejected["false_rsu"] == 1


def test_admission_counts_but_changes_nothing_on_a_rejected_cycle():
    adm = Admission(AdmissionConfig(max_age_s=0.5, max_skew_s=0.05))
    pose = np.eye(4)

    def decode(payload):
        if payload == b"bad":
            raise codec.CodecError("bad")
        return payload

    rsu = FeatureMessage(0, AgentKind.RSU, 1.0, pose, b"ok")
    with pytest.raises(NoAnchorError):
        adm.admit([replace(rsu, payload=b"bad")], 1.05, decode)
    assert adm.now is None and adm.rejected == {"undecodable": 1}
    got = adm.admit([FeatureMessage(5, AgentKind.CAV, 1.0, pose, b"c"), rsu], 1.05, decode)
    assert [m.agent_id for m in got.messages] == [0, 5] and got.decoded == [b"ok", b"c"]
    adm.commit(1.0)
    with pytest.raises(TimeOrderError):
        adm.commit(1.0)
    with pytest.raises(ConfigError):
        AdmissionConfig(max_age_s=float("nan"))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_hostile_mixes_leave_the_honest_run_untouched(scene, seed):
    from conductor.core.mutate import STRATEGIES, mutate

    frames, messages, model, _ = scene
    rng = np.random.default_rng(seed)
    honest, attacked = _pipeline(scene, "joint"), _pipeline(scene, "joint")
    prev = messages[0]
    for k, (frame, msgs) in enumerate(zip(frames, messages, strict=True)):
        now = frame.t + 0.1
        pool = _hostile(msgs, prev, model)[: None if k else -1]  # nothing late at first
        twin = pool.pop(8)  # the second copy of the id sent twice goes with the first
        hostile = [pool[i] for i in rng.choice(len(pool), int(rng.integers(1, 6)), False)]
        if any(h is pool[7] for h in hostile):
            hostile.append(twin)
        for _ in range(int(rng.integers(1, 5))):  # damaged payloads from fresh ids
            victim = msgs[int(rng.integers(len(msgs)))]
            strategy = STRATEGIES[int(rng.integers(len(STRATEGIES)))]
            payload = mutate(victim.payload, msgs[0].payload, strategy, rng)
            spoof = 50_000 + int(rng.integers(10**6))
            hostile.append(replace(victim, agent_id=spoof, kind=AgentKind.CAV, payload=payload))
        mixed = list(msgs) + hostile
        order = rng.permutation(len(mixed))
        a = honest.step(msgs, now)
        b = attacked.step([mixed[i] for i in order], now)
        assert b.decision.selected_ids == a.decision.selected_ids
        np.testing.assert_array_equal(b.world.tracks.ids, a.world.tracks.ids)
        np.testing.assert_array_equal(b.world.tracks.boxes, a.world.tracks.boxes)
        assert b.timings == a.timings and b.payload == a.payload
        prev = msgs


def test_a_per_vehicle_canvas_anchors_on_a_cav_and_refuses_an_rsu_claim():
    """anchor_kind CAV: the configured vehicle anchors; a message with its id but the
    RSU kind, or the RSU kind from another id, is a false anchor claim."""
    import numpy as np

    from conductor.core.contracts import AgentKind, FeatureMessage
    from conductor.edge.admission import Admission, AdmissionConfig

    adm = Admission(AdmissionConfig(rsu_id=1007, anchor_kind=AgentKind.CAV))
    pose = np.eye(4)
    msgs = [
        FeatureMessage(1007, AgentKind.CAV, 1.0, pose, b"a"),
        FeatureMessage(1009, AgentKind.CAV, 1.0, pose, b"b"),
        FeatureMessage(0, AgentKind.RSU, 1.0, pose, b"c"),
    ]
    out = adm.admit(msgs, 1.05, lambda payload: payload)
    assert [m.agent_id for m in out.messages] == [1007, 1009]
    assert adm.rejected["false_rsu"] == 1
    forged = [FeatureMessage(1007, AgentKind.RSU, 1.1, pose, b"a")]
    with pytest.raises(NoAnchorError):
        adm.admit(forged, 1.15, lambda payload: payload)
    assert adm.rejected["false_rsu"] == 2


def test_a_cav_claiming_a_shifted_pose_is_not_fused(scene):
    """A CAV that echoes the RSU's map under a pose 7 m off is left out of the update
    (static-all fuses every CAV) and counted; with the check off it is fused. (The
    untrained model's PSM is flat, so the RSU's message gets a PSM with objects.)"""
    from conductor.edge.pose_check import PoseCheckConfig

    frames, messages, model, predictor = scene
    rsu = messages[0][0]
    decoded = model.decode(rsu.payload)
    psm = np.zeros(decoded.psm_q.shape, np.float32)
    rng = np.random.default_rng(5)
    cells: list[tuple[int, int]] = []
    while len(cells) < 10:  # irregular objects, 4+ cells apart
        r, c = (int(v) for v in rng.integers(3, psm.shape[1] - 3, 2))
        if all(max(abs(r - a), abs(c - b)) >= 4 for a, b in cells):
            cells.append((r, c))
            psm[:, r - 1 : r + 2, c - 1 : c + 2] = 0.4
            psm[:, r, c] = 0.9
    payload = codec.encode(decoded.features, psm, model.config.codec)
    rsu = replace(rsu, payload=payload)
    shifted = rsu.pose.copy()
    shifted[0, 3] += 7.0
    forger = FeatureMessage(4242, AgentKind.CAV, rsu.t_sense, shifted, payload)
    results = {}
    for check in (None, PoseCheckConfig()):
        pipe = EdgePipeline(
            model, predictor, PAPER_A10, policy("static-all"), clock=FakeClock(),
            timing="modelled", admission_config=AdmissionConfig(pose_check=check),
        )  # fmt: skip
        out = pipe.step([rsu, *messages[0][1:], forger], frames[0].t + 0.1)
        results[check is None] = (out, pipe)
    fused_off, pipe_off = results[True]
    fused_on, pipe_on = results[False]
    assert 4242 in fused_off.decision.selected_ids and not pipe_off.rejected
    assert 4242 not in fused_on.decision.selected_ids
    assert pipe_on.rejected == {"pose_inconsistent": 1}
    assert pipe_on.admission.pose_checks[4242].claimed_matches == 0
    # the honest CAVs (flat PSMs: nothing to check against) are still fused
    assert set(fused_on.decision.selected_ids) == set(fused_off.decision.selected_ids) - {4242}


def test_a_cycle_without_the_rsus_message_fuses_its_cavs_at_the_rsus_last_pose(scene):
    frames, messages, model, _ = scene
    pipe = _pipeline(scene)
    with pytest.raises(NoAnchorError):  # no RSU pose known yet
        pipe.step(messages[0][1:], frames[0].t + 0.1)
    assert pipe.admission.anchor_absent_cycles == 0
    pipe.step(messages[0], frames[0].t + 0.1)
    cavs = messages[1][1:]
    result = pipe.step(cavs, frames[1].t + 0.1)
    assert pipe.admission.anchor_absent_cycles == 1
    world = result.world
    assert world.selected_ids[0] == messages[0][0].agent_id and world.k_cav == len(cavs)
    assert world.t_represent == min(m.t_sense for m in cavs)
    # the stand-in: the RSU's last pose, an empty map of the RSU's shape
    admission = Admission(AdmissionConfig())
    first = admission.admit(messages[0], frames[0].t + 0.1, model.decode)
    assert not first.anchor_absent
    admitted = admission.admit(cavs, frames[1].t + 0.1, model.decode)
    assert admitted.anchor_absent and admitted.messages[0].payload == b""
    np.testing.assert_array_equal(admitted.messages[0].pose, messages[0][0].pose)
    blank = admitted.decoded[0]
    assert blank.cells.size == 0 and not blank.psm_q.any()
    assert blank.psm_q.shape == first.decoded[0].psm_q.shape


def test_without_cavs_or_for_a_moving_anchor_nothing_stands_in(scene):
    frames, messages, model, _ = scene
    admission = Admission(AdmissionConfig())
    admission.admit(messages[0], frames[0].t + 0.1, model.decode)
    with pytest.raises(NoAnchorError):  # no CAV message either
        admission.admit([], frames[1].t + 0.1, model.decode)
    ego = messages[0][1]
    per_vehicle = Admission(AdmissionConfig(rsu_id=ego.agent_id, anchor_kind=AgentKind.CAV))
    per_vehicle.admit(messages[0][1:], frames[0].t + 0.1, model.decode)
    others = [m for m in messages[1][1:] if m.agent_id != ego.agent_id]
    with pytest.raises(NoAnchorError):  # a vehicle's canvas moves with it: no stale pose
        per_vehicle.admit(others, frames[1].t + 0.1, model.decode)
    off = Admission(AdmissionConfig(anchor_fallback=False))
    off.admit(messages[0], frames[0].t + 0.1, model.decode)
    with pytest.raises(NoAnchorError):
        off.admit(messages[1][1:], frames[1].t + 0.1, model.decode)
