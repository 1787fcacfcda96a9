"""Each agent's sweep through the shipped perception, once per distinct sweep.

Every closed-loop method that uses real perception encodes the same kind of thing:
each contributor's sweep → its uplink message (compressed features + PSM) and its
own single-agent detections (the heads of the same forward pass: what late fusion
merges, what ego-only tracks, what the ego adds to the edge's world model). The
encoder's forward pass is the run's cost (≈ 0.1 s per agent on one core here), and the
runs of one scenario cell and seed sense identical sweeps until the ego first acts
differently, so :class:`SweepEncoder` memoizes each sweep's outputs under a digest of
everything the forward pass reads (agent, kind, sense time, reported pose, points,
intensities). A hit returns exactly what a fresh pass would; sharing one encoder
across methods only saves time.

:func:`sense` takes each frame's sensor noise from a generator of (seed, tick) alone,
so a sweep is a function of the scene at that instant, not of how many sweeps a
method took before (``late-paper`` senses at 20 Hz, the other methods at 10 Hz:
their common frames are the same sweeps).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from conductor.closedloop.methods import CLOSED_LOOP_ENCODER_DTYPE
from conductor.core.contracts import AgentScan, Detections, FeatureMessage, Frame
from conductor.perception.model import WorldFusion
from conductor.sim.simulator import LocaleSimulator

if TYPE_CHECKING:
    from conductor.closedloop.scenarios import Scenario

MAX_ENTRIES = 4096  # ≈ 20 KB each (message + boxes): ≈ 80 MB at most
_NOISE_STREAM = 0x5E45


def sense(sim: LocaleSimulator) -> Frame:
    """The frame now, its sensor noise drawn from (the run's seed, the tick) only."""
    tick = int(round(sim.traffic.t / sim.config.traffic.dt))
    return sim.sense(np.random.default_rng([sim.seed, _NOISE_STREAM, tick]))


@dataclass(frozen=True)
class Sensed:
    """One agent's sweep, encoded: its uplink message and its own detections
    (locale frame, at the sweep's sense time)."""

    message: FeatureMessage
    detections: Detections


@dataclass
class SweepEncoder:
    model: WorldFusion
    max_entries: int = MAX_ENTRIES
    hits: int = 0
    misses: int = 0
    _memo: OrderedDict[bytes, Sensed] = field(default_factory=OrderedDict)

    def encode(self, frame: Frame) -> tuple[Sensed, ...]:
        """Every agent's sweep of ``frame``, in the frame's agent order."""
        return tuple(self.encode_scan(scan) for scan in frame.agents)

    def encode_scan(self, scan: AgentScan) -> Sensed:
        key = _digest(scan)
        found = self._memo.get(key)
        if found is not None:
            self.hits += 1
            self._memo.move_to_end(key)
            return found
        self.misses += 1
        message, out = self.model.message_of(scan)
        boxes = self.model.agent_detections(out, message.pose, message.t_sense)
        sensed = Sensed(message, boxes)
        self._memo[key] = sensed
        while len(self._memo) > self.max_entries:
            self._memo.popitem(last=False)
        return sensed


def shipped_encoder(
    scenario: Scenario,
    encoder_dtype: str = CLOSED_LOOP_ENCODER_DTYPE,
    warp_sampling: str = "bilinear",
    lattice: bool = False,
    box_refine: str = "on",
) -> SweepEncoder:
    """A sweep memo over the shipped perception of ``scenario``'s world, its contributor
    backbone in ``encoder_dtype`` (fp32, bf16, or auto: ``resolve_encoder_dtype``) and its
    edge resampling maps with ``warp_sampling`` (``PerceptionConfig.warp_sampling``; the
    edge methods share this model), every contributor on the locale's lattice or not
    (``PerceptionConfig.lattice``), uplinking its own boxes for the edge's refinement by the rule
    ``box_refine`` names or not (``WorldFusion.set_box_refine``: on, add, off). The
    options are set on a view of the shipped model (``WorldFusion.with_options``), never
    on the shipped model itself: the edge methods given this encoder run their pipelines
    on ``encoder.model``."""
    from conductor.eval.edge_setup import shipped_models

    shipped = shipped_models(scenario.sim, scenario.seed)[0]
    return SweepEncoder(
        shipped.with_options(
            encoder_dtype=encoder_dtype,
            warp_sampling=warp_sampling,
            lattice=lattice,
            box_refine=box_refine,
        )
    )


def _digest(scan: AgentScan) -> bytes:
    h = hashlib.blake2b(digest_size=20)
    agent = scan.agent
    h.update(np.array([agent.agent_id, int(agent.kind)], np.int64).tobytes())
    h.update(np.array([scan.cloud.t_sense], np.float64).tobytes())
    h.update(np.ascontiguousarray(scan.reported_pose, np.float64).tobytes())
    h.update(np.ascontiguousarray(scan.cloud.xyz).tobytes())
    h.update(np.ascontiguousarray(scan.cloud.intensity).tobytes())
    return h.digest()
