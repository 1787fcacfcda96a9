"""The service's edge logic on a hand-made clock: the same world models as the
pipeline driven directly, untouched by duplicates, reordering or a skewed clock;
the selective uplink; membership."""

import numpy as np
import pytest

from conductor.control.cost_model import PAPER_A10
from conductor.control.policy import policy
from conductor.core.clock import FakeClock
from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.edge.pipeline import EdgePipeline
from conductor.perception import codec
from conductor.service.edge_core import EdgeCore, ServiceConfig
from conductor.service.envelope import MsgType, seal
from conductor.service.keys import AgentKey, Keyring

BASE = 1_800_000_000.0  # wall-clock times, as the service runs


def _pipeline(scene, name="static-all"):
    _, _, model, predictor = scene
    return EdgePipeline(
        model, predictor, PAPER_A10, policy(name), clock=FakeClock(), timing="modelled"
    )


def _shift(m, dt=BASE, payload=None):
    return FeatureMessage(m.agent_id, m.kind, m.t_sense + dt, m.pose, payload or m.payload)


@pytest.fixture
def setup(scene):
    frames, messages, _, _ = scene
    keys = {m.agent_id: AgentKey.generate(m.agent_id) for ms in messages for m in ms}
    return frames, messages, keys


def _core(scene, keys, name="static-all", **cfg):
    return EdgeCore(
        _pipeline(scene, name), Keyring(tuple(keys.values())), np.random.default_rng(0),
        ServiceConfig(radio=False, **cfg),
    )  # fmt: skip


class Seq:
    n = 0

    def __call__(self):
        Seq.n += 1
        return Seq.n


def _direct(scene, name="static-all", drop=frozenset()):
    frames, messages, _, _ = scene
    pipe = _pipeline(scene, name)
    out = []
    for f, ms in zip(frames, messages, strict=True):
        kept = [_shift(m) for m in ms if m.agent_id not in drop]
        out.append(pipe.step(kept, f.t + BASE + 0.06))
    return out


def _same(a, b):
    assert a.decision.selected_ids == b.decision.selected_ids
    assert np.array_equal(a.world.tracks.ids, b.world.tracks.ids)
    assert np.array_equal(a.world.tracks.boxes, b.world.tracks.boxes)
    assert a.payload == b.payload


def test_the_core_publishes_what_the_pipeline_publishes_driven_directly(scene, setup):
    frames, messages, keys = setup
    core, seq = _core(scene, keys), Seq()
    got = []
    for f, ms in zip(frames, messages, strict=True):
        for m in ms:
            assert core.intake(seal(keys[m.agent_id], _shift(m), seq()), f.t + BASE + 0.02) == (
                "accepted"
            )
        got.append(core.cycle(f.t + BASE + 0.06).result)
    for a, b in zip(got, _direct(scene), strict=True):
        _same(a, b)
    assert any(len(r.world.tracks) for r in got)


def test_duplicated_and_reordered_frames_never_change_a_track(scene, setup):
    frames, messages, keys = setup
    core, seq = _core(scene, keys), Seq()
    got, previous = [], []
    for f, ms in zip(frames, messages, strict=True):
        now = f.t + BASE + 0.06
        sealed = [seal(keys[m.agent_id], _shift(m), seq()) for m in ms]
        late = [seal(keys[m.agent_id], m, seq()) for m in previous]  # the last cycle's, again
        for frame in [*sealed, *sealed[::-1], *late]:
            core.intake(frame, now - 0.03)
        got.append(core.cycle(now).result)
        previous = [_shift(m) for m in ms]
    for a, b in zip(got, _direct(scene), strict=True):
        _same(a, b)
    rejected = core.rejected()
    assert rejected["gate.replayed"] == sum(len(ms) for ms in messages)  # the second copies
    assert rejected["jitter.stale"] == sum(len(ms) for ms in messages[:-1])


def test_a_contributor_with_its_clock_two_seconds_ahead_is_rejected_and_nothing_else_moves(
    scene, setup
):
    frames, messages, keys = setup
    skewed = messages[0][1].agent_id
    core, seq = _core(scene, keys), Seq()
    got = []
    for f, ms in zip(frames, messages, strict=True):
        for m in ms:
            dt = BASE + (2.0 if m.agent_id == skewed else 0.0)
            core.intake(seal(keys[m.agent_id], _shift(m, dt), seq()), f.t + BASE + 0.02)
        got.append(core.cycle(f.t + BASE + 0.06).result)
    assert core.rejected()["gate.out_of_window"] == sum(
        1 for ms in messages for m in ms if m.agent_id == skewed
    )
    for a, b in zip(got, _direct(scene, drop={skewed}), strict=True):
        _same(a, b)


def test_psm_only_contributors_are_chosen_and_asked_but_never_fused(scene, setup):
    frames, messages, keys = setup
    core, seq = _core(scene, keys), Seq()
    cavs = [m.agent_id for m in messages[0] if m.kind == AgentKind.CAV]
    psm_only = set(cavs[::2])
    for f, ms in zip(frames, messages, strict=True):
        for m in ms:
            lean = m.agent_id in psm_only
            msg = _shift(m, payload=codec.psm_only(m.payload) if lean else None)
            mtype = MsgType.PSM_ONLY if lean else MsgType.FEATURES
            core.intake(seal(keys[m.agent_id], msg, seq(), mtype), f.t + BASE + 0.02)
        res = core.cycle(f.t + BASE + 0.06).result
        present = {m.agent_id for m in ms if m.kind == AgentKind.CAV}
        assert set(res.world.next_selected_ids.tolist()) == present  # static-all asks all
        assert set(res.decision.selected_ids[1:]) == present - psm_only
    assert core.bytes_in["PSM_ONLY"] > 0 and core.bytes_in["FEATURES"] > core.bytes_in["PSM_ONLY"]


def test_a_silent_agent_is_dropped_and_readmitted_when_it_returns(scene, setup):
    frames, messages, keys = setup
    core, seq = _core(scene, keys, drop_after_s=0.15), Seq()
    quiet = messages[0][1].agent_id
    events = []
    for k, (f, ms) in enumerate(zip(frames, messages, strict=True)):
        for m in ms:
            if m.agent_id == quiet and 1 <= k <= 2:
                continue
            core.intake(seal(keys[m.agent_id], _shift(m), seq()), f.t + BASE + 0.02)
        out = core.cycle(f.t + BASE + 0.06)
        events.append([e for e in out.events if e[1] == quiet])
    assert events[0] == [("joined", quiet)]
    assert events[1] == [] and events[2] == [("dropped", quiet)]
    assert events[3] == [("joined", quiet)] and quiet in core.active


def test_the_radio_holds_frames_until_their_emulated_arrival(scene, setup):
    frames, messages, keys = setup
    core = EdgeCore(
        _pipeline(scene), Keyring(tuple(keys.values())), np.random.default_rng(0),
        ServiceConfig(radio=True),
    )  # fmt: skip
    f, ms = frames[0], messages[0]
    t_recv = f.t + BASE + 0.001
    for i, m in enumerate(ms):
        core.intake(seal(keys[m.agent_id], _shift(m), i + 1), t_recv)
    early = core.cycle(t_recv + 0.001)  # the uplink takes > 1 ms
    assert early.result is None and early.skipped == "no_rsu_message"
    late = core.cycle(t_recv + 0.45)
    assert late.result is not None and late.result.decision.selected_ids[0] == 0
    assert core.counts["accepted"] + core.counts["radio_lost"] == len(ms)
    assert len(late.result.decision.selected_ids) == core.counts["accepted"]


def test_a_chosen_cav_without_features_is_replaced_by_the_best_that_sent_them(scene, setup):
    from conductor.control.selection import DISTANCE_GATE_M, eligible

    frames, messages, keys = setup
    core, seq = _core(scene, keys, name="occlusion-aware"), Seq()  # fixed K_cav = 4
    for f, ms in zip(frames, messages, strict=True):
        cavs = [m for m in ms if m.kind == AgentKind.CAV]
        lean = {m.agent_id for m in cavs[::2]}
        for m in ms:
            msg = _shift(m, payload=codec.psm_only(m.payload) if m.agent_id in lean else None)
            mtype = MsgType.PSM_ONLY if m.agent_id in lean else MsgType.FEATURES
            core.intake(seal(keys[m.agent_id], msg, seq(), mtype), f.t + BASE + 0.02)
        res = core.cycle(f.t + BASE + 0.06).result
        rsu_xy = ms[0].pose[:2, 3]
        ok = eligible(np.array([m.pose[:2, 3] - rsu_xy for m in cavs]), DISTANCE_GATE_M)
        can = [m.agent_id for m, o in zip(cavs, ok, strict=True) if o and m.agent_id not in lean]
        fused = set(res.decision.selected_ids[1:])
        asked = set(res.world.next_selected_ids.tolist())
        assert fused <= set(can) and len(fused) == min(4, len(can))
        assert fused <= asked  # the fused ones keep sending, the chosen ones start
        assert len(asked) >= len(fused)


def test_an_input_driven_cycle_waits_for_the_rsu_and_last_ticks_feature_senders(scene, setup):
    frames, messages, keys = setup
    core, seq = _core(scene, keys, cycle_start="inputs"), Seq()
    cavs = [m.agent_id for m in messages[0] if m.kind == AgentKind.CAV]
    lean, silent = cavs[0], cavs[1]  # PSM only at tick 0; silent at ticks 2 and 3

    def send(k, only=None, skip=()):
        for m in messages[k]:
            if (only is not None and m.agent_id not in only) or m.agent_id in skip:
                continue
            psm = k == 0 and m.agent_id == lean
            msg = _shift(m, payload=codec.psm_only(m.payload) if psm else None)
            mtype = MsgType.PSM_ONLY if psm else MsgType.FEATURES
            core.intake(seal(keys[m.agent_id], msg, seq(), mtype), frames[k].t + BASE + 0.01)

    def ready(k):
        core.admit(frames[k].t + BASE + 0.02)
        return core.inputs_in(frames[k].t + BASE)

    assert not ready(0)  # no RSU frame yet
    send(0, only={0})
    assert ready(0)  # nobody sent features the tick before
    send(0, skip={0})
    assert core.cycle(frames[0].t + BASE + 0.03).result is not None
    send(1, only={0})
    assert not ready(1)  # the CAVs that sent features at tick 0 are due
    send(1, skip={0, lean})
    assert ready(1)  # all but the one that sent only its PSM at tick 0
    assert core.cycle(frames[1].t + BASE + 0.03).result is not None
    send(2, skip={silent})
    assert not ready(2)  # it sent features at tick 1
    assert core.cycle(frames[2].t + BASE + 0.085).result is not None  # the phase: go without
    send(3, skip={silent})
    assert ready(3)  # it sent nothing at tick 2: no longer waited for


def test_the_cycle_start_is_checked():
    with pytest.raises(Exception, match="cycle_start"):
        ServiceConfig(cycle_start="whenever")


def test_frames_a_gate_process_passed_give_the_same_world_models(scene, setup):
    """The edge side of ``serve --gate process``: frames a separate gate passed are
    scheduled as the inline gate's, its counters become the edge's, and a frame that
    is not a passed frame is refused on the link."""
    from conductor.service.envelope import Gate, Rejected, open_passed

    frames, messages, keys = setup
    core, seq = _core(scene, keys), Seq()
    remote = Gate(Keyring(tuple(keys.values())))  # the child's gate, here in-process
    got = []
    for f, ms in zip(frames, messages, strict=True):
        t_recv = f.t + BASE + 0.02
        for m in ms:
            frame = seal(keys[m.agent_id], _shift(m), seq())
            for copy in (frame, frame):  # the second copy is a replay: the gate refuses it
                try:
                    remote.check(copy, t_recv)
                except Rejected:
                    continue
                assert core.intake_passed(copy, t_recv) == "accepted"
        got.append(core.cycle(f.t + BASE + 0.06).result)
    for a, b in zip(got, _direct(scene), strict=True):
        _same(a, b)
    n = sum(len(ms) for ms in messages)
    report = {
        "received": 2 * n,
        "accepted": remote.accepted,
        "rejected": remote.rejected,
        "accepted_by_agent": {str(a): k for a, k in remote.accepted_by_agent.items()},
    }
    core.gate_report(report)
    core.gate_report(report)  # running totals: a repeated report adds nothing
    assert core.counts["received"] == 2 * n and core.rejected()["gate.replayed"] == n
    assert core.gate_accepted == n and sum(core.accepted_by_agent.values()) == n
    assert core.intake_passed(b"CNDU" + bytes(60), BASE) == "malformed"
    assert core.rejected()["link.malformed"] == 1
    m = _shift(messages[0][0])
    env = open_passed(seal(keys[m.agent_id], m, seq()))
    assert env.message.agent_id == m.agent_id and env.message.payload == m.payload
    np.testing.assert_array_equal(env.message.pose, m.pose)


def test_the_service_counts_uplinked_boxes_their_senders_psm_does_not_support(scene, setup):
    frames, messages, keys = setup
    _, _, model, _ = scene
    core, seq = _core(scene, keys), Seq()
    f, ms = frames[0], messages[0]
    cav = ms[1]
    dec = model.decode(cav.payload)
    forged = dec.boxes[:1].copy()
    forged[0, 7] = 0.99  # far more confident than the untrained sender's PSM anywhere
    payload = codec.encode(dec.features, dec.psm, model.config.codec, [*dec.boxes[:-1], *forged])
    for m in ms:
        msg = _shift(m, payload=payload if m is cav else None)
        core.intake(seal(keys[m.agent_id], msg, seq()), f.t + BASE + 0.02)
    res = core.cycle(f.t + BASE + 0.06).result
    assert core.rejected() == {"admission.unsupported_boxes": 1}
    assert cav.agent_id in res.decision.selected_ids  # the message itself is fused
