"""A contributor running the simulator for its own sensor: messages on the wall clock,
sweeps that do not depend on what was skipped, and a slow compute that skips sweeps."""

import time
from dataclasses import dataclass

import numpy as np
import pytest
import zmq

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.eval.edge_setup import shipped_perception
from conductor.perception import codec
from conductor.service.contributor import Contributor, ContributorConfig
from conductor.service.envelope import Gate, GateConfig
from conductor.service.launcher import free_port
from conductor.service.ops import JsonLog, StopFlag
from conductor.service.sim_source import SimSource
from conductor.sim.ids import RSU_AGENT_ID
from conductor.sim.simulator import LocaleSimulator


@pytest.fixture(scope="module")
def model():
    return shipped_perception("ideal")


def test_a_simulated_agent_encodes_its_own_sweep_on_the_wall_clock(tiny_config, model):
    sim = LocaleSimulator(tiny_config, 6)
    cav = sim.cooperating_ids()[1]
    source = SimSource(sim, cav, model, sense_seed=6)
    assert source.kind == AgentKind.CAV and source.present(0)
    ready = source.produce(0, 1234.5, StopFlag(None, install=False))
    full, psm = ready.message(True), ready.message(False)
    assert full.agent_id == cav and full.t_sense == pytest.approx(1234.5)
    decoded = codec.decode(full.payload, model.config.codec_limits)
    assert len(decoded.cells) > 0
    assert len(psm.payload) < len(full.payload) / 2
    assert len(codec.decode(psm.payload, model.config.codec_limits).cells) == 0
    assert SimSource(LocaleSimulator(tiny_config, 6), RSU_AGENT_ID, model, 6).kind == AgentKind.RSU


def test_sweeps_do_not_depend_on_the_ticks_skipped(tiny_config, model):
    stop = StopFlag(None, install=False)
    every = SimSource(LocaleSimulator(tiny_config, 6), RSU_AGENT_ID, model, 6)
    for k in range(3):
        assert every.present(k)
        last = every.produce(k, float(k), stop).message(True)
    jumped = SimSource(LocaleSimulator(tiny_config, 6), RSU_AGENT_ID, model, 6)
    assert jumped.present(2)
    assert jumped.produce(2, 2.0, stop).message(True).payload == last.payload
    with pytest.raises(ValueError):
        jumped.present(1)  # the traffic cannot run backwards


@dataclass
class _SlowReady:
    msg: FeatureMessage

    def message(self, features: bool) -> FeatureMessage:
        return self.msg


@dataclass
class _SlowSource:
    """Every sweep takes ``compute_s`` (longer than two periods at 20 Hz)."""

    compute_s: float = 0.12
    agent_id: int = RSU_AGENT_ID
    kind: AgentKind = AgentKind.RSU
    frame_rate: float = 20.0

    def present(self, k):
        return True

    def produce(self, k, t_sense, stop):
        time.sleep(self.compute_s)
        return _SlowReady(FeatureMessage(self.agent_id, self.kind, t_sense, np.eye(4), b"p" * 32))


def test_a_compute_slower_than_the_period_skips_sweeps_and_keeps_the_grid():
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    pull = zmq.Context.instance().socket(zmq.PULL)
    pull.setsockopt(zmq.LINGER, 0)
    pull.bind(endpoint)
    try:
        cfg = ContributorConfig(endpoint, endpoint, selective=False)
        contributor = Contributor(_SlowSource(), None, cfg, JsonLog("test", stream=None))
        summary = contributor.run(StopFlag(1.0, install=False))
        gate = Gate(
            None, GateConfig(max_age_s=30.0, require_signature=False, rate_hz=1e3, burst=100.0)
        )
        times = []
        while pull.poll(200):
            times.append(gate.check(pull.recv(), time.time()).message.t_sense)
    finally:
        pull.close(0)
    sent = summary["sent"]["features"]
    assert 5 <= sent <= 10  # ~1 s / 0.15 s, never the 20 the period would give
    assert summary["skipped_compute"] >= 2 * (sent - 1)
    assert summary["compute_ms"]["p50"] >= 120
    steps = np.diff(times) * 20.0  # on the 50 ms grid, two or more sweeps apart
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-3)
    assert np.all(np.round(steps) >= 3)
