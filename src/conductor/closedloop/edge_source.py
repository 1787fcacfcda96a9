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

from conductor.closedloop.late_source import LATE_PERIOD_S, LIDAR_PERIOD_S, LateSource
from conductor.closedloop.sensing import SweepEncoder, sense
from conductor.core.contracts import Detections, WorldModel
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
    encoder: SweepEncoder
    engine: ReplayEngine
    period_s: float = 0.1  # the edge's cycle
    published: int = 0
    lost: int = 0
    _own: Detections | None = None

    def publish(
        self, sim: LocaleSimulator, t: float, ego_id: int
    ) -> tuple[WorldModel, float] | None:
        frame = sense(sim)
        sensed = self.encoder.encode(frame)
        ego = [s for s, a in zip(sensed, frame.agents, strict=True) if a.agent.agent_id == ego_id]
        self._own = ego[0].detections if ego else None
        update = self.engine.cycle(EncodedFrame(frame, tuple(s.message for s in sensed)))
        if update is None:
            return None
        self.published += 1
        aoi = update.aoi
        if aoi.drop_penalty > 0:  # the downlink lost it: the ego keeps the one it has
            self.lost += 1
            return None
        world = update.result.world
        return world, world.t_represent + (aoi.total - aoi.consume) / 1e3

    def own_detections(self) -> Detections | None:
        """The ego's own boxes from its latest sweep (its forward pass for the uplink)."""
        return self._own


def edge_source(
    method: str,
    sim_config,
    seed: int,
    timing: Timing = "modelled",
    encoder: SweepEncoder | None = None,
) -> EdgeSource:
    """The shipped models, the policy's pipeline and the default network model;
    ``encoder``: share one sweep memo across the methods of a cell and seed."""
    model = encoder.model if encoder is not None else None
    model, pipeline = _shipped_pipeline(EDGE_POLICIES[method], sim_config, seed, timing, model)
    engine = ReplayEngine(pipeline, np.random.default_rng([seed, 0xED6E]), AoIModel())
    return EdgeSource(encoder or SweepEncoder(model), engine)


def late_source(
    method: str,
    sim_config,
    seed: int,
    timing: Timing = "modelled",
    encoder: SweepEncoder | None = None,
) -> LateSource:
    """Late fusion ("late"; "late-paper" re-senses every 50 ms; "late-wbf" merges by
    weighted box fusion) or ego-only ("ego-only"):
    the shipped models, the edge's tracker and prediction (every moving track fresh),
    the default network model."""
    model = encoder.model if encoder is not None else None
    model, pipeline = _shipped_pipeline("static-all", sim_config, seed, timing, model)
    rng = np.random.default_rng([seed, 0x1A7E])
    return LateSource(
        encoder or SweepEncoder(model), pipeline, AoIModel(), rng,
        ego_only=method == "ego-only",
        sense_period_s=LATE_PERIOD_S if method == "late-paper" else LIDAR_PERIOD_S,
        merge="wbf" if method == "late-wbf" else "nms",
    )  # fmt: skip


def _shipped_pipeline(
    policy: str, sim_config, seed: int, timing: Timing, model: WorldFusion | None = None
):
    """(perception, an edge pipeline running ``policy`` with it and the shipped
    predictor); ``model``: the encoder's view of the shipped perception (None: the
    shipped model as it is)."""
    from conductor.eval.edge_setup import build_pipeline, shipped_models

    shipped, predictor = shipped_models(sim_config, seed)
    model = shipped if model is None else model
    return model, build_pipeline(model, predictor, policy, seed, timing=timing)
