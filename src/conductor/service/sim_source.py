"""A contributor that runs the simulator for its own sensor (``contribute --simulate``).

Every contributor process runs the same deterministic locale (preset, scene seed), so
they all see one world: tick k is scene frame k, sensed at ``epoch + k / frame_rate``.
At each tick the process moves its traffic to frame k, sweeps its own LiDAR only (the
other agents' sweeps are not its to take), encodes the sweep with the shipped weights
and hands the message to the contributor, so the encoder's time is this machine's, not
a draw. A sweep whose compute runs past the next sweep's time makes the contributor
skip the sweeps it had no time for; the traffic still moves through them.

The sensor noise of sweep k is drawn from ``(scene seed, agent, k)``: a contributor's
sweeps do not depend on how many it skipped. They are not bit-identical to a recording
of the same seed (the recorder draws one stream for every agent in turn).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.errors import ConfigError
from conductor.perception import codec
from conductor.service.ops import StopFlag
from conductor.sim.ids import RSU_AGENT_ID
from conductor.sim.simulator import LocaleSimulator


@dataclass(frozen=True)
class _Encoded:
    full: FeatureMessage

    def message(self, features: bool) -> FeatureMessage:
        if features:
            return self.full
        return replace(self.full, payload=codec.psm_only(self.full.payload))


class SimSource:
    """One agent of a running simulator, encoding its own sweeps (a
    ``contributor.MessageSource``). ``model``: a ``WorldFusion`` with its weights."""

    def __init__(self, sim: LocaleSimulator, agent_id: int, model, sense_seed: int) -> None:
        if agent_id < 0:
            raise ConfigError(f"agent id must be >= 0, got {agent_id}")
        self.sim = sim
        self.model = model
        self.agent_id = int(agent_id)
        self.kind = AgentKind.RSU if agent_id == RSU_AGENT_ID else AgentKind.CAV
        self.frame_rate = sim.config.frame_rate
        self.sense_seed = int(sense_seed)
        self._at = 0  # the scene frame the traffic is at

    def present(self, k: int) -> bool | None:
        if k < self._at:
            raise ValueError(f"tick {k} is before the simulator's frame {self._at}")
        self.sim.advance(k - self._at)
        self._at = k
        return self.agent_id in self.sim.cooperating_ids()

    def produce(self, k: int, t_sense: float, stop: StopFlag) -> _Encoded | None:
        if k != self._at:
            raise ValueError("produce() must follow present() for the same tick")
        rng = np.random.default_rng([self.sense_seed, self.agent_id, k])
        frame = self.sim.sense(rng, only=self.agent_id)
        scan = next((s for s in frame.agents if s.agent.agent_id == self.agent_id), None)
        if scan is None:  # cannot happen after present() said so; kept as a typed error
            raise ValueError(f"agent {self.agent_id} is not in frame {k}")
        msg, _ = self.model.message_of(scan)
        # an unsynchronised sweep is older than the frame by its phase: keep that on the
        # wall clock
        lag = float(msg.t_sense) - float(frame.t)
        return _Encoded(replace(msg, t_sense=t_sense + lag))


def simulated_agents(config, seed: int, seconds: float, limit: int | None = None) -> list[int]:
    """The RSU, then the CAVs cooperating in the most frames of the first ``seconds``
    (ties: lower id), traffic only; at most ``limit`` agents."""
    sim = LocaleSimulator(config, seed, lidar="rsu")
    present: dict[int, int] = {}
    for _ in range(max(1, int(round(seconds * config.frame_rate)))):
        for a in sim.cooperating_ids():
            present[a] = present.get(a, 0) + 1
        sim.advance()
    cavs = sorted((a for a in present if a != RSU_AGENT_ID), key=lambda a: (-present[a], a))
    agents = [RSU_AGENT_ID, *cavs]
    return agents[:limit] if limit else agents
