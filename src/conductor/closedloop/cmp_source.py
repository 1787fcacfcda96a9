"""The CMP-class per-AV arm: the ego fuses its neighbours on its own canvas.

As in per-vehicle cooperative perception and prediction (CMP and its class): the ego
anchors fusion itself. Every 100 ms it takes its own sweep's message and those of the
cooperating CAVs around it (V2V; no RSU, no edge), fuses them on the canvas centred
on itself with the same perception, tracks and predicts with the same pipeline
(policy ``static-all``: every neighbour, no runtime control) and consumes its own
output: no downlink. Its neighbours' messages come over the radio (the uplink model's
delay and loss stand in for the sidelink's); its own is on board. The edge code is the
same ``EdgePipeline`` / ``ReplayEngine``, with the ego as the anchor
(``AdmissionConfig(rsu_id=ego, anchor_kind=CAV)``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from conductor.closedloop.sensing import SweepEncoder, sense
from conductor.core.contracts import AgentKind, Detections, FeatureMessage, WorldModel
from conductor.edge.admission import AdmissionConfig
from conductor.edge.engine import ReplayEngine
from conductor.edge.pipeline import EdgePipeline
from conductor.network.aoi import AoIModel, AoISample
from conductor.network.transport import Trip
from conductor.perception.encoded import EncodedFrame
from conductor.prediction.predictor import LearnedPredictor
from conductor.sim.simulator import LocaleSimulator


@dataclass(frozen=True)
class OnBoardTransport:
    """The neighbours' messages by radio, the anchor's own on board; no downlink."""

    aoi: AoIModel
    anchor_id: int

    def trips(
        self, messages: Sequence[FeatureMessage], n_active: int, rng: np.random.Generator
    ) -> list[Trip]:
        trips = self.aoi.trips(messages, n_active, rng)
        return [
            replace(t, uplink_ms=0.0) if t.message.agent_id == self.anchor_id else t for t in trips
        ]

    def compose(
        self, fused: Sequence[Trip], edge_ms: float, rng: np.random.Generator, recipients: int
    ) -> AoISample:
        s = self.aoi.compose(fused, edge_ms, rng, recipients)
        return replace(s, serialize=0.0, downlink=0.0, deserialize=0.0, drop_penalty=0.0)


# The authors' vehicle side keeps only the detections within ±140.8 m along and ±38.4 m
# across the ego's heading (shared/notes/authors_code.md, "Inference"): at 14 m/s the
# arm then sees crossing traffic ≈ 2.7 s before the conflict, the paper's figure.
AUTHORS_EGO_RANGE_M = (140.8, 38.4)


@dataclass
class CmpSource:
    """``detection_range_m``: the arm's range filter before tracking (None: its whole
    ±64 m canvas; ``AUTHORS_EGO_RANGE_M``: the authors' vehicle side, method
    ``cmp-range``)."""

    encoder: SweepEncoder
    predictor: LearnedPredictor
    seed: int
    detection_range_m: tuple[float, float] | None = None
    period_s: float = 0.1
    published: int = 0
    _engine: ReplayEngine | None = None
    _own: Detections | None = None
    _ego: int = field(default=-1)

    def publish(
        self, sim: LocaleSimulator, t: float, ego_id: int
    ) -> tuple[WorldModel, float] | None:
        engine = self._engine_for(ego_id)
        frame = sense(sim)
        sensed = [
            (scan, s)
            for scan, s in zip(frame.agents, self.encoder.encode(frame), strict=True)
            if scan.agent.kind == AgentKind.CAV
        ]
        own = [s for scan, s in sensed if scan.agent.agent_id == ego_id]
        if not own:  # the ego is not cooperating (out of range): nothing to anchor
            return None
        self._own = own[0].detections
        messages = tuple(s.message for _, s in sensed)
        update = engine.cycle(EncodedFrame(frame, messages))
        if update is None:
            return None
        self.published += 1
        world = update.result.world
        return world, world.t_represent + (update.aoi.total - update.aoi.consume) / 1e3

    def own_detections(self) -> Detections | None:
        """Already fused: the ego's boxes are in its own world model."""
        return None

    def _engine_for(self, ego_id: int) -> ReplayEngine:
        if self._engine is None or self._ego != ego_id:
            from conductor.control.cost_model import profile as load_profile
            from conductor.control.policy import policy
            from conductor.eval.edge_setup import controller_config

            pol = policy("static-all")
            pipeline = EdgePipeline(
                self.encoder.model,
                self.predictor,
                load_profile("paper-a10"),
                pol,
                controller_config(pol, 130.0),
                rng=np.random.default_rng(self.seed),
                timing="modelled",
                admission_config=AdmissionConfig(rsu_id=ego_id, anchor_kind=AgentKind.CAV),
                detection_range_m=self.detection_range_m,
            )
            rng = np.random.default_rng([self.seed, 0xC3B])
            self._engine = ReplayEngine(pipeline, rng, OnBoardTransport(AoIModel(), ego_id))
            self._ego = ego_id
        return self._engine
