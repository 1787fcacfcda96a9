import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.errors import ContractError, TimeOrderError
from conductor.core.geometry import pose_matrix
from conductor.edge.jitter_buffer import JitterBuffer, JitterConfig

POSE = pose_matrix(0, 0, 1.8, 0.0)


def _msg(agent, t):
    kind = AgentKind.RSU if agent == 0 else AgentKind.CAV
    return FeatureMessage(agent, kind, t, POSE, b"x")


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


# --------------------------------------------------------------------------- properties
# A random schedule of pushes (agent, source-time offset, arrival delay) and drains
# against the invariants written in the module docstring.

_ARRIVALS = [0.0, 0.1, 0.2, 0.3, 0.4, 0.0, 0.1, 0.2, float("nan"), float("inf")]
_step = st.one_of(
    st.tuples(
        st.just("push"),
        st.sampled_from(range(5)),  # agent id (0 is the RSU)
        st.sampled_from(range(-8, 3)),  # t_sense - now, in 0.1 s
        st.sampled_from(_ARRIVALS),  # arrival - now, s
    ),
    st.tuples(st.just("drain"), st.sampled_from(range(3))),  # clock advance, in 0.1 s
)


def _check_schedule(schedule, capacity, per_agent, tracked):
    """Run a schedule of pushes and drains, asserting the invariants after each step."""
    cfg = JitterConfig(
        capacity=capacity, per_agent=per_agent, max_age_s=0.5, max_tracked_agents=tracked
    )
    buf = JitterBuffer(cfg)
    now = 10.0
    last_released: dict[int, float] = {}
    for step in schedule:
        if step[0] == "push":
            _, agent, dt, delay = step
            msg = _msg(agent, round(now + 0.1 * dt, 3))
            held = buf.push(msg, now + delay, now)
            # 3: an honest answer
            assert held == any(e.message is msg for es in buf._held.values() for e in es)
        else:
            now = round(now + 0.1 * step[1], 3)
            out = buf.drain(now)
            agents = [m.agent_id for m in out]
            assert len(agents) == len(set(agents))  # one per agent
            assert [m.t_sense for m in out] == sorted(m.t_sense for m in out)
            for m in out:  # 1: per-agent order over the buffer's life
                assert m.t_sense > last_released.get(m.agent_id, -1.0)
                assert m.t_sense >= now - cfg.max_age_s
                last_released[m.agent_id] = m.t_sense
        # 2: bounded memory
        assert len(buf) <= capacity
        assert all(len(es) <= per_agent for es in buf._held.values())
        assert len(buf._released) <= tracked
        assert sum(len(es) for es in buf._held.values()) == len(buf)


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(
    st.lists(_step, min_size=6, max_size=40),
    st.integers(1, 6),
    st.integers(1, 3),
    st.integers(1, 4),
)
def test_invariants_hold_over_any_schedule(schedule, capacity, per_agent, tracked):
    _check_schedule(schedule, capacity, per_agent, tracked)


def _random_schedules(seed, count, steps=30):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        schedule = []
        for _ in range(steps):
            if rng.random() < 0.6:
                arrival = _ARRIVALS[rng.integers(len(_ARRIVALS))]
                schedule.append(("push", int(rng.integers(5)), int(rng.integers(-8, 3)), arrival))
            else:
                schedule.append(("drain", int(rng.integers(3))))
        yield schedule, int(rng.integers(1, 7)), int(rng.integers(1, 4)), int(rng.integers(1, 5))


def test_invariants_hold_over_seeded_random_schedules():
    for args in _random_schedules(seed=18, count=1500):
        _check_schedule(*args)


@pytest.mark.slow
def test_invariants_hold_over_many_random_schedules():
    for args in _random_schedules(seed=1818, count=40_000, steps=60):
        _check_schedule(*args)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.integers(1, 300))
def test_a_flood_from_other_ids_never_evicts_the_rsu(flood):
    buf = JitterBuffer(JitterConfig(capacity=20))
    rsu = FeatureMessage(0, AgentKind.RSU, 1.0, POSE, b"r")
    assert buf.push(rsu, 1.01, now=1.05)
    for k in range(flood):
        buf.push(_msg(1000 + k, 1.04), 1.02, now=1.05)  # fresher than the RSU's
    out = buf.drain(now=1.1)
    assert out[0] is rsu
    assert len(out) == min(flood, 19) + 1


def test_non_finite_times_are_rejected_and_drain_refuses_a_bad_clock():
    buf = JitterBuffer()
    assert not buf.push(_msg(1, 1.0), float("nan"), now=1.0)
    assert not buf.push(_msg(1, 1.0), 1.0, now=float("inf"))
    assert buf.dropped == {"non_finite_arrival": 2}
    assert buf.push(_msg(1, 1.0), 1.0, now=1.0)
    for bad in (float("nan"), float("inf")):
        with pytest.raises(TimeOrderError):
            buf.drain(bad)
    assert len(buf) == 1  # nothing changed
    assert [m.agent_id for m in buf.drain(1.1)] == [1]
    with pytest.raises(TimeOrderError):
        buf.drain(1.0)  # backwards


def test_an_older_message_arriving_after_a_newer_one_is_never_released():
    buf = JitterBuffer()
    buf.push(_msg(1, 0.9), arrival=1.3, now=1.0)  # sensed first, arrives late
    buf.push(_msg(1, 1.0), arrival=1.05, now=1.05)
    assert [m.t_sense for m in buf.drain(1.1)] == [1.0]
    assert buf.drain(1.4) == []  # the older one is gone, not released after the newer
    assert buf.dropped["superseded"] == 1
    assert not buf.push(_msg(1, 0.95), arrival=1.4, now=1.4)


def test_push_says_false_for_a_message_evicted_at_once():
    buf = JitterBuffer(JitterConfig(capacity=2, max_age_s=10.0))
    assert buf.push(_msg(1, 0.5), 0.6, now=0.6)
    assert buf.push(_msg(2, 0.4), 0.6, now=0.6)
    assert not buf.push(_msg(3, 0.1), 0.6, now=0.6)  # the oldest: overflow drops it
    assert len(buf) == 2 and buf.dropped["overflow"] == 1
