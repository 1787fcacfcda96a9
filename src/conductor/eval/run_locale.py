"""Drive the edge service over a simulated (or recorded) locale, as the offline profiler.

Per 10 Hz frame: every cooperating agent encodes its sweep into a message. That is
each vehicle's own compute, in parallel, on its own hardware, so its latency is
*modelled* (the AoI model's backbone term), not this machine's time. Messages reach
the jitter buffer after the backbone time plus a sampled uplink delay; the edge cycle
(100 ms after sensing) drains the buffer and runs ``EdgePipeline.step`` — the edge
compute *is* measured here — and AoI is composed from the measured edge compute and
the sampled terms. One row per update is logged.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from conductor.core.contracts import Detections, Frame
from conductor.edge.jitter_buffer import JitterBuffer
from conductor.edge.pipeline import EdgePipeline, StepResult
from conductor.eval.encoded import EncodedFrame
from conductor.network.aoi import AOI_BOUND_MS, AoIModel
from conductor.network.delay_table import lognormal_from_mean_p95

CYCLE_S = 0.1


@dataclass(frozen=True)
class UpdateRow:
    frame: int
    t: float
    n_agents: int
    k_cav: int
    selected_ids: str
    tracks: int
    fresh: int
    cached: int
    linear: int
    stationary: int
    filter_ms: float
    decode_ms: float
    fuse_ms: float
    detect_ms: float
    track_ms: float
    predict_ms: float
    serialize_ms: float
    edge_ms: float
    planned_ms: float
    payload_bytes: int
    aoi_backbone_ms: float
    aoi_uplink_ms: float
    aoi_serdes_ms: float
    aoi_downlink_ms: float
    aoi_consume_ms: float
    aoi_drop_ms: float
    aoi_ms: float
    recall: float  # of the world model's tracks
    occluded_recall: float
    det_recall: float  # of this update's detections (the fused perception alone)
    det_occluded_recall: float
    det_hidden_recall: float  # RSU-hidden: no RSU return (the point-count flag)
    gt: int
    gt_occluded: int
    gt_hidden: int


def centre_recall(
    boxes_found: np.ndarray, frame: Frame, half_extent: float, gate: float = 1.5
) -> tuple[float, float, float, int, int, int]:
    """Recall of boxes (tracks or detections) against visible in-locale ground truth.

    One-to-one matching within ``gate`` metres of centre distance; returns total,
    RSU-occluded (line-of-sight flag) and RSU-hidden (point-count flag) recall, then the
    three ground-truth counts. A recall with no ground truth to find is NaN.
    """
    boxes, occ, hidden = visible_ground_truth(frame, half_extent)
    hit = centre_hits(boxes, boxes_found, gate)

    def share(mask: np.ndarray) -> float:
        return float(hit[mask].mean()) if mask.any() else float("nan")

    return (
        share(np.ones(len(boxes), bool)),
        share(occ),
        share(hidden),
        len(boxes),
        int(occ.sum()),
        int(hidden.sum()),
    )


def centre_hits(gt_boxes: np.ndarray, found: np.ndarray, gate: float = 1.5) -> np.ndarray:
    """(M,) bool: ground-truth boxes matched one-to-one (Hungarian on centre distance)
    by a found box within ``gate`` metres."""
    hit = np.zeros(len(gt_boxes), bool)
    if len(gt_boxes) and len(found):
        d = np.hypot(
            gt_boxes[:, None, 0] - found[None, :, 0], gt_boxes[:, None, 1] - found[None, :, 1]
        )
        r, c = linear_sum_assignment(np.where(d <= gate, d, 1e6))
        hit[r[d[r, c] <= gate]] = True
    return hit


def visible_ground_truth(
    frame: Frame, half_extent: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """In-locale objects inside the canvas with >= 3 returns from the cooperating agents:
    their boxes, line-of-sight RSU-occlusion flags and point-count (hidden) flags."""
    gt = frame.gt
    keep = (
        gt.in_locale
        & (gt.visible_points.sum(axis=1) >= 3)
        & (np.abs(gt.boxes[:, 0]) < half_extent)
        & (np.abs(gt.boxes[:, 1]) < half_extent)
    )
    return gt.boxes[keep], gt.rsu_occluded[keep], gt.rsu_occluded_points[keep]


def oracle_scorer(frame: Frame, half_extent: float, gate: float = 1.5):
    """Correct detections (1.5 m one-to-one) against ground truth: the oracle's objective."""
    boxes, _, _ = visible_ground_truth(frame, half_extent)

    def score(det: Detections) -> int:
        return int(centre_hits(boxes, det.boxes, gate).sum())

    return score


def run_frames(
    pipeline: EdgePipeline,
    frames: Iterable[EncodedFrame],
    aoi: AoIModel,
    rng: np.random.Generator,
    on_update: Callable[[UpdateRow], None] | None = None,
    on_result: Callable[[StepResult, Frame], None] | None = None,
) -> list[UpdateRow]:
    """Run the edge over encoded frames (see :func:`conductor.eval.encoded.encode_frames`)."""
    buffer = JitterBuffer()
    rows: list[UpdateRow] = []
    half_extent = pipeline.perception.config.grid.half_extent
    for encoded in frames:
        frame = encoded.frame
        backbone_ms: dict[int, float] = {}
        now = frame.t + CYCLE_S
        n = len(frame.agents)
        for msg in encoded.messages:
            backbone_ms[msg.agent_id] = float(
                lognormal_from_mean_p95(aoi.backbone_mean_ms, aoi.backbone_p95_ms, rng)
            )
            up = aoi.uplink.delay(n, len(msg.payload), rng)
            buffer.push(msg, arrival=frame.t + (backbone_ms[msg.agent_id] + up) / 1e3, now=now)
        messages = buffer.drain(now)
        if not any(m.agent_id == 0 for m in messages):
            continue  # the RSU's message is late this cycle: nothing to anchor
        oracle = oracle_scorer(frame, half_extent)
        result = pipeline.step(messages, now=now, oracle=oracle)
        d = result.decision
        edge = result.timings.total
        sample = aoi.compose(
            edge,
            len(d.selected_ids),
            rng,
            backbone_ms=np.array([backbone_ms.get(i, 0.0) for i in d.selected_ids]),
        )
        recall, occ_recall, _, n_gt, n_occ, n_hidden = centre_recall(
            result.world.tracks.boxes, frame, half_extent
        )
        det_recall, det_occ_recall, det_hidden_recall, _, _, _ = centre_recall(
            result.detections.boxes, frame, half_extent
        )
        tm = result.timings
        row = UpdateRow(
            frame=frame.index,
            t=frame.t,
            n_agents=n,
            k_cav=d.k_cav,
            selected_ids=" ".join(str(i) for i in d.selected_ids),
            tracks=len(result.world.tracks),
            fresh=d.fresh,
            cached=d.cached,
            linear=d.linear,
            stationary=d.stationary,
            filter_ms=tm.filter,
            decode_ms=tm.decode,
            fuse_ms=tm.fuse,
            detect_ms=tm.detect,
            track_ms=tm.track,
            predict_ms=tm.predict,
            serialize_ms=tm.serialize,
            edge_ms=edge,
            planned_ms=d.estimated_ms,
            payload_bytes=len(result.payload),
            aoi_backbone_ms=sample.backbone,
            aoi_uplink_ms=sample.uplink,
            aoi_serdes_ms=sample.serialize + sample.deserialize,
            aoi_downlink_ms=sample.downlink,
            aoi_consume_ms=sample.consume,
            aoi_drop_ms=sample.drop_penalty,
            aoi_ms=sample.total,
            recall=recall,
            occluded_recall=occ_recall,
            det_recall=det_recall,
            det_occluded_recall=det_occ_recall,
            det_hidden_recall=det_hidden_recall,
            gt=n_gt,
            gt_occluded=n_occ,
            gt_hidden=n_hidden,
        )
        rows.append(row)
        if on_update:
            on_update(row)
        if on_result:
            on_result(result, frame)
    return rows


def write_log(rows: list[UpdateRow], path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(UpdateRow.__dataclass_fields__))
        writer.writeheader()
        for row in rows:
            writer.writerow(asdict(row))


def summarize(
    rows: list[UpdateRow], deadline_ms: float, bound_ms: float = AOI_BOUND_MS
) -> dict[str, float]:
    if not rows:
        return {"updates": 0.0}
    edge = np.array([r.edge_ms for r in rows])
    aoi = np.array([r.aoi_ms for r in rows])
    gt = np.array([r.gt for r in rows])
    occ = np.array([r.gt_occluded for r in rows])
    rec = np.array([r.recall for r in rows])
    orec = np.array([r.occluded_recall for r in rows])
    return {
        "updates": float(len(rows)),
        "n_agents_mean": float(np.mean([r.n_agents for r in rows])),
        "k_cav_mean": float(np.mean([r.k_cav for r in rows])),
        "edge_mean_ms": float(edge.mean()),
        "edge_p95_ms": float(np.percentile(edge, 95)),
        "edge_over_deadline_pct": 100.0 * float(np.mean(edge > deadline_ms)),
        "aoi_mean_ms": float(aoi.mean()),
        "aoi_p95_ms": float(np.percentile(aoi, 95)),
        "compliance_pct": 100.0 * float(np.mean(aoi <= bound_ms)),
        "recall": float(np.nansum(rec * gt) / max(gt[np.isfinite(rec)].sum(), 1)),
        "rsu_occluded_recall": float(np.nansum(np.nan_to_num(orec) * occ) / max(occ.sum(), 1)),
        "tracks_mean": float(np.mean([r.tracks for r in rows])),
        "fresh_mean": float(np.mean([r.fresh for r in rows])),
        "payload_mean_bytes": float(np.mean([r.payload_bytes for r in rows])),
    }
