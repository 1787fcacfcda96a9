"""The gate: every rejection reason, before any payload byte is decoded; rejected
frames never change what the next honest frame sees; attack corpora and fuzzing."""

import struct

import numpy as np
import pytest

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.service.envelope import (
    FLAG_ED25519,
    HEADER,
    REASONS,
    Gate,
    GateConfig,
    MsgType,
    Rejected,
    seal,
)
from conductor.service.keys import SCHEMES, AgentKey, Keyring

NOW = 1_800_000_000.0


@pytest.fixture(params=SCHEMES)
def keys(request):
    return {a: AgentKey.generate(a, request.param) for a in (0, 1000, 1001)}


@pytest.fixture
def gate(keys):
    return Gate(Keyring(tuple(keys.values())))


def _msg(agent=1000, t=NOW - 0.02, payload=b"payload-bytes", kind=AgentKind.CAV):
    pose = np.eye(4)
    pose[:3, 3] = (3.0, -2.0, 1.5)
    return FeatureMessage(agent, kind, t, pose, payload)


def _reason(gate, frame, now=NOW):
    with pytest.raises(Rejected) as exc:
        gate.check(frame, now)
    return exc.value.reason


def test_an_honest_frame_passes_with_its_header_fields(gate, keys):
    env = gate.check(seal(keys[1000], _msg(), 5, MsgType.PSM_ONLY), NOW)
    assert env.sequence == 5 and env.msg_type == MsgType.PSM_ONLY and not env.has_features
    assert env.message.agent_id == 1000 and env.message.payload == b"payload-bytes"
    assert env.message.pose[0, 3] == 3.0 and env.message.t_sense == NOW - 0.02
    assert gate.accepted == 1 and not gate.rejected


def test_each_rejection_reason(keys):
    ring = Keyring(tuple(keys.values()))
    gate = Gate(ring, GateConfig(max_frame_bytes=4096, burst=2, rate_hz=10.0))
    good = seal(keys[1000], _msg(), 10)
    cases = {
        "oversized": seal(keys[1000], _msg(payload=b"x" * 5000), 11),
        "malformed": good[:20],
        "version": good[:4] + bytes([9]) + good[5:],
        "unsigned": seal(None, _msg(), 12),
        "forged": good[:-1] + bytes([good[-1] ^ 1]),
        "spoofed_id": seal(keys[1001], _msg(agent=1000), 13),
    }
    for reason, frame in cases.items():
        assert _reason(gate, frame) == reason, reason
    unknown = AgentKey.generate(1000, keys[1000].scheme)
    assert _reason(gate, seal(unknown, _msg(), 14)) == "forged"  # a key the edge never issued
    gate.check(good, NOW)
    assert _reason(gate, good) == "replayed"
    assert _reason(gate, seal(keys[1000], _msg(), 9)) == "replayed"  # older sequence
    assert _reason(gate, seal(keys[1000], _msg(t=NOW + 2.0), 20)) == "out_of_window"
    assert _reason(gate, seal(keys[1000], _msg(t=NOW - 0.8), 21)) == "out_of_window"
    bad_pose = bytearray(seal(None, _msg(), 22))
    struct.pack_into("<d", bad_pose, HEADER.size + 8, float("nan"))
    open_gate = Gate(None, GateConfig(require_signature=False))
    assert _reason(open_gate, bytes(bad_pose)) == "bad_pose"
    gate.check(seal(keys[1000], _msg(), 30), NOW)  # the burst of 2 is now spent
    assert _reason(gate, seal(keys[1000], _msg(), 31)) == "rate_limited"
    gate.check(seal(keys[1000], _msg(t=NOW + 0.05), 32), NOW + 0.15)  # refilled at 10 Hz
    assert set(gate.rejected) | {"bad_pose", "too_many_agents"} == set(REASONS)


def test_a_frame_signed_under_the_other_scheme_is_forged_and_flags_are_checked():
    hmac_key, ed_key = AgentKey.generate(1000), AgentKey.generate(1000, "ed25519")
    gate = Gate(Keyring((ed_key,)))
    assert gate.check(seal(ed_key, _msg(), 1), NOW).sequence == 1
    # The HMAC key's id is unknown here; a frame that claims the Ed25519 key's id under
    # an HMAC tag (or the other way round) is forged, whatever its tag.
    assert _reason(gate, seal(hmac_key, _msg(), 2)) == "forged"
    lie = bytearray(seal(ed_key, _msg(), 3))
    lie[7] &= ~FLAG_ED25519  # says HMAC: its length no longer matches the header
    assert _reason(gate, bytes(lie)) == "malformed"
    head = bytearray(seal(ed_key, _msg(), 4)[: -ed_key.tag_bytes])
    head[7] = FLAG_ED25519  # an Ed25519 flag without the signed bit
    assert _reason(gate, bytes(head)) == "malformed"
    ring = Keyring((hmac_key,))
    as_hmac = seal(ed_key, _msg(), 5)
    assert _reason(Gate(ring), as_hmac) == "forged"  # unknown key id
    assert gate.accepted == 1


def test_rejected_frames_do_not_change_the_state_an_honest_frame_meets(gate, keys):
    evil = seal(keys[1000], _msg(), 10**15)
    forged = evil[: -keys[1000].tag_bytes] + bytes(keys[1000].tag_bytes)
    spoof = seal(keys[1001], _msg(agent=1000), 10**15)
    future = seal(keys[1000], _msg(t=NOW + 5), 10**15)
    for frame in (forged, spoof, future):
        with pytest.raises(Rejected):
            gate.check(frame, NOW)
    assert gate.last_sequence(1000) is None
    assert gate.check(seal(keys[1000], _msg(), 1), NOW).sequence == 1


def test_an_attack_corpus_of_ten_thousand_frames_is_rejected_entirely(gate, keys):
    rng = np.random.default_rng(0)
    gate.check(seal(keys[1000], _msg(), 10**6), NOW)  # the replay target
    honest = seal(keys[1000], _msg(), 10**6)
    corpus = []
    for i in range(10_000):
        kind = i % 4
        seq = 10**6 + 1 + i
        if kind == 0:
            corpus.append(seal(None, _msg(), seq))
        elif kind == 1:
            frame = bytearray(seal(keys[1000], _msg(), seq))
            frame[int(rng.integers(0, len(frame)))] ^= 1 << int(rng.integers(0, 8))
            corpus.append(bytes(frame))
        elif kind == 2:
            corpus.append(seal(keys[int(rng.choice([0, 1001]))], _msg(agent=1000), seq))
        else:
            corpus.append(honest)
    reasons = []
    for frame in corpus:
        with pytest.raises(Rejected) as exc:
            gate.check(frame, NOW)
        reasons.append(exc.value.reason)
    assert gate.accepted == 1
    assert set(reasons) <= {"unsigned", "forged", "spoofed_id", "replayed", "malformed",
                            "version", "out_of_window"}  # fmt: skip
    assert reasons[3::4] == ["replayed"] * 2500 and reasons[::4] == ["unsigned"] * 2500


def test_random_and_mutated_frames_only_ever_raise_rejected(gate, keys):
    rng = np.random.default_rng(1)
    base = seal(keys[1001], _msg(agent=1001), 1)
    for i in range(3000):
        if i % 2:
            frame = rng.bytes(int(rng.integers(0, 400)))
        else:
            b = bytearray(base)
            for _ in range(int(rng.integers(1, 6))):
                b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
            cut = int(rng.integers(0, len(b) + 1))
            frame = bytes(b[:cut] if i % 3 == 0 else b)
        try:
            gate.check(frame, NOW)
        except Rejected:
            pass
    assert gate.accepted <= 1  # only the unmutated frame (if a mutation was a no-op)


def test_without_keys_the_gate_remembers_a_bounded_number_of_agents():
    gate = Gate(None, GateConfig(require_signature=False, max_agents=3))
    for agent in (1, 2, 3):
        gate.check(seal(None, _msg(agent=agent), 1), NOW)
    assert _reason(gate, seal(None, _msg(agent=4), 1)) == "too_many_agents"
    gate.check(seal(None, _msg(agent=2, t=NOW - 0.01), 2), NOW)  # known agents go on
