import pytest

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.errors import ContractError
from conductor.core.geometry import pose_matrix
from conductor.edge.jitter_buffer import JitterBuffer, JitterConfig

POSE = pose_matrix(0, 0, 1.8, 0.0)


def _msg(agent, t):
    return FeatureMessage(agent, AgentKind.CAV, t, POSE, b"x")


def test_reorders_late_packets_and_keeps_newest_per_agent():
    buf = JitterBuffer()
    assert buf.push(_msg(1, 0.2), arrival=0.25, now=0.25)
    assert buf.push(_msg(2, 0.1), arrival=0.26, now=0.26)  # late but older source time
    assert buf.push(_msg(1, 0.1), arrival=0.27, now=0.27)
    out = buf.drain(now=0.3)
    assert [(m.agent_id, m.t_sense) for m in out] == [(2, 0.1), (1, 0.2)]
    assert buf.dropped["superseded"] == 1


def test_not_yet_arrived_messages_wait_without_blocking():
    buf = JitterBuffer()
    buf.push(_msg(1, 0.1), arrival=0.35, now=0.1)
    assert buf.drain(now=0.3) == []
    assert [m.agent_id for m in buf.drain(now=0.4)] == [1]


def test_rejects_duplicates_stale_future_and_counts():
    buf = JitterBuffer(JitterConfig(max_age_s=0.5))
    assert buf.push(_msg(1, 1.0), 1.0, now=1.0)
    assert not buf.push(_msg(1, 1.0), 1.01, now=1.01)  # duplicate
    buf.drain(now=1.05)
    assert not buf.push(_msg(1, 0.9), 1.1, now=1.1)  # older than what was fused
    assert not buf.push(_msg(3, 0.2), 1.1, now=1.1)  # older than max age
    assert not buf.push(_msg(4, 2.0), 1.1, now=1.1)  # from the future
    assert buf.dropped == {"duplicate": 1, "stale": 2, "future": 1}
    with pytest.raises(ContractError):  # a NaN time never becomes a message at all
        _msg(5, float("nan"))


def test_bounded_drops_oldest_source_time():
    buf = JitterBuffer(JitterConfig(capacity=3, max_age_s=10.0))
    for k, t in enumerate([0.4, 0.1, 0.3, 0.2]):
        buf.push(_msg(k, t), arrival=0.5, now=0.5)
    assert len(buf) == 3 and buf.dropped["overflow"] == 1
    out = buf.drain(now=0.5)
    assert sorted(m.t_sense for m in out) == [0.2, 0.3, 0.4]
    assert {m.agent_id for m in out} == {0, 2, 3}  # agent 1 sent the oldest: dropped
    assert len(buf) == 0
