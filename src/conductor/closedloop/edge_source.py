"""The edge methods of the closed loop: the same edge as every other run.

Every 100 ms the simulator senses (RSU and every cooperating CAV, the ego among
them), each contributor encodes its sweep with the shipped perception, and the frame
goes through :meth:`ReplayEngine.cycle` — uplink trips, jitter buffer,
``EdgePipeline.step`` with the policy's controller, AoI composed from the fused
messages' trips and the downlink draw. The world model reaches the ego when its
composed age says (sense → decoded at the recipient; the consume lag is the planner's
own 50 ms tick), or never when the downlink draw lost it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from conductor.core.contracts import WorldModel
from conductor.edge.engine import ReplayEngine
from conductor.edge.timer import Timing
from conductor.network.aoi import AoIModel
from conductor.perception.encoded import EncodedFrame
from conductor.perception.model import WorldFusion
from conductor.sim.simulator import LocaleSimulator

# closed-loop method → the edge policy it runs (eval.edge_setup / control.policy)
EDGE_POLICIES = {"static": "static-all", "joint": "joint", "joint-paper": "joint-paper"}


@dataclass
class EdgeSource:
    model: WorldFusion
    engine: ReplayEngine
    published: int = 0
    lost: int = 0

    def publish(self, sim: LocaleSimulator, t: float) -> tuple[WorldModel, float] | None:
        frame = sim.sense()
        messages = tuple(self.model.message_of(s)[0] for s in frame.agents)
        update = self.engine.cycle(EncodedFrame(frame, messages))
        if update is None:
            return None
        self.published += 1
        aoi = update.aoi
        if aoi.drop_penalty > 0:  # the downlink lost it: the ego keeps the one it has
            self.lost += 1
            return None
        world = update.result.world
        return world, world.t_represent + (aoi.total - aoi.consume) / 1e3


def edge_source(method: str, sim_config, seed: int, timing: Timing = "modelled") -> EdgeSource:
    """The shipped models, the policy's pipeline and the default network model."""
    from conductor.eval.edge_setup import build_pipeline, shipped_models

    model, predictor = shipped_models(sim_config, seed)
    pipeline = build_pipeline(model, predictor, EDGE_POLICIES[method], seed, timing=timing)
    engine = ReplayEngine(pipeline, np.random.default_rng([seed, 0xED6E]), AoIModel())
    return EdgeSource(model, engine)
