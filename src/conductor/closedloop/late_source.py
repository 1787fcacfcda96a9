"""Object-level methods of the closed loop: late fusion and ego-only.

**Late fusion** (the paper's LF baseline, §5.10): every contributor (the RSU and each
cooperating CAV) detects on its own sweep and uplinks its box list (a few hundred
bytes); the edge merges the lists that arrived when its cycle closes (rotated NMS
over every agent's boxes in the locale frame; ``late-wbf``: weighted box fusion across
agents, :mod:`~conductor.perception.box_merge`) and runs the same tracking, prediction
and serialization as the feature-level edge (:meth:`EdgePipeline.step_merged`),
publishing every 50 ms, "since per-agent 3D detection and the object-level merge are
both cheap". Its AoI: the last merged list's detector + uplink time, the edge's
modelled track/predict/serialize time, the multicast downlink.

**Ego-only**: the ego alone, on board: its own detections, tracked and predicted by
the same code on the vehicle; no radio. Its age is its detector's time plus the
tracking and prediction time.

**Sensing rate.** Every LiDAR of the simulator sweeps at 10 Hz, so an agent has a new
box list every 100 ms. Both methods close their merge 50 ms after sensing and publish
at most every 50 ms, but only a tick with new sweeps makes a new world model
(``sense_period_s`` = 0.1, the default). ``late-paper`` keeps the earlier reading of
the paper's "publishes every 50 ms": every agent re-senses each 50 ms, a LiDAR at
twice its rate, which also doubles the closed loop's encoder work
(``decisions/2026-12-21-late-fusion-rate.md``).

Both take their boxes from the same forward pass as the feature-level methods
(:class:`~conductor.closedloop.sensing.SweepEncoder`): one perception for all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from conductor.closedloop.sensing import Sensed, SweepEncoder, sense
from conductor.core.contracts import AgentKind, Detections, WorldModel
from conductor.core.errors import TimeOrderError
from conductor.edge.pipeline import EdgePipeline
from conductor.network.aoi import AoIModel
from conductor.network.delay_table import lognormal_from_mean_p95
from conductor.perception.box_merge import Merge, merge_boxes
from conductor.sim.simulator import LocaleSimulator

LATE_PERIOD_S = 0.05  # LF publishes once per planner tick (paper §5.10)
LIDAR_PERIOD_S = 0.1  # every simulated LiDAR sweeps at 10 Hz
BOX_BYTES = 36  # 7 float32 box terms, score, class
LIST_HEADER_BYTES = 64  # agent id, sequence, sense time, pose


def box_list_bytes(n_boxes: int) -> int:
    """The uplink payload of one agent's box list."""
    return LIST_HEADER_BYTES + BOX_BYTES * n_boxes


@dataclass
class LateSource:
    """``ego_only``: only the ego's own sweep, tracked on board (no radio)."""

    encoder: SweepEncoder
    pipeline: EdgePipeline
    aoi: AoIModel
    rng: np.random.Generator
    ego_only: bool = False
    period_s: float = LATE_PERIOD_S
    sense_period_s: float = LIDAR_PERIOD_S  # LATE_PERIOD_S: late-paper (a new sweep each tick)
    merge: Merge = "nms"  # "wbf": late-wbf (weighted box fusion across agents)
    published: int = 0
    lost: int = 0

    def publish(
        self, sim: LocaleSimulator, t: float, ego_id: int
    ) -> tuple[WorldModel, float] | None:
        stride = max(1, int(round(self.sense_period_s / self.period_s)))
        if int(round(t / self.period_s)) % stride:
            return None  # no agent has swept since the last merge: nothing new
        frame = sense(sim)
        scans = [s for s in frame.agents if not self.ego_only or s.agent.agent_id == ego_id]
        if not scans:
            return None
        sensed = [self.encoder.encode_scan(s) for s in scans]
        ages = self._ages(sensed)
        cut = 1e3 * self.period_s  # the merge closes one period after sensing
        arrived = [k for k, age in enumerate(ages) if age <= cut]
        if not arrived:  # nothing reached the edge before its cycle closed
            return None
        last_ms = max(ages[k] for k in arrived)
        merged = [sensed[k].detections for k in arrived]
        iou = self.encoder.model.config.nms_iou
        detections = merge_boxes(merged, iou, frame.t, self.merge)
        ids = [int(sensed[k].message.agent_id) for k in arrived]
        try:
            result = self.pipeline.step_merged(detections, t + self.period_s, ids)
        except TimeOrderError:
            return None
        self.published += 1
        edge_ms = result.timings.total
        if self.ego_only:
            return result.world, frame.t + (last_ms + edge_ms) / 1e3
        upstream = last_ms + edge_ms + self.aoi.serialize_ms
        recipients = max(1, len(scans) - 1)
        down, _consume, drop = self.aoi.delivery(upstream, recipients, self.rng)
        if drop > 0:
            self.lost += 1
            return None
        return result.world, frame.t + (upstream + down + self.aoi.deserialize_ms) / 1e3

    def own_detections(self) -> Detections | None:
        """The ego's boxes are already merged into this method's world model."""
        return None

    def _ages(self, sensed: list[Sensed]) -> list[float]:
        """Each box list's age at the edge, ms: detector time + uplink (inf: lost)."""
        det = np.atleast_1d(
            lognormal_from_mean_p95(
                self.aoi.backbone_mean_ms, self.aoi.backbone_p95_ms, self.rng, len(sensed)
            )
        )
        if self.ego_only:
            return [float(d) for d in det]
        ages = []
        for s, d in zip(sensed, det, strict=True):
            if self.aoi.rsu_wired and s.message.kind == AgentKind.RSU:
                up = 0.0
            else:
                size = box_list_bytes(len(s.detections))
                up = self.aoi.uplink.send(len(sensed), size, self.rng)
            ages.append(float(d + up) if np.isfinite(up) else float("inf"))
        return ages
