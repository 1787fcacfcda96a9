"""Drive the edge service over a simulated (or recorded) locale and log every update.

The loop is :class:`conductor.edge.engine.ReplayEngine` (one uplink draw per message
decides its arrival and is its age; the AoI is that of the messages each update
fused). This module builds the edge a run needs (the shipped models, the policy, the
oracle injected from :mod:`conductor.eval.oracle`), turns each
:class:`~conductor.edge.engine.Update` into one logged row with recall against ground
truth, and summarises the rows.
"""

from __future__ import annotations

import csv
import gc
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from conductor.core.contracts import Frame
from conductor.edge.engine import EngineConfig, ReplayEngine, Update
from conductor.edge.pipeline import EdgePipeline, StepResult
from conductor.edge.timer import Timing
from conductor.eval.edge_setup import build_pipeline, shipped_models
from conductor.eval.metrics import centre_recall
from conductor.eval.oracle import OracleSelector
from conductor.network.aoi import AOI_BOUND_MS, AoIModel
from conductor.perception.encoded import EncodedFrame, encode_frames, without_clouds
from conductor.perception.model import WorldFusion
from conductor.sim.config import SimConfig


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
    m_hat: float  # the adaptive-K plan's track estimate for its K_cav (NaN: no plan)
    m_hat_paper: float  # the paper's ρ̄K estimate for the same K_cav
    m_hat_union: float  # the union-of-views estimate (before slack)
    new_objects: int  # objects the chosen CAVs bring into the RSU's blind cells
    deadline_ms: float  # D_t the controller planned with
    bound_ms: float  # Z: the tightest recipient's AoI bound at this update
    cost_error: float  # |planned − measured| / measured stage time at this update's load
    payload_bytes: int
    aoi_backbone_ms: float
    aoi_uplink_ms: float
    aoi_skew_ms: float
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


def encode_locale(
    model: WorldFusion,
    frames: Iterable[Frame],
    on_frame: Callable[[EncodedFrame], None] | None = None,
) -> list[EncodedFrame]:
    """Every contributor's message of every frame, encoded up front (kept without the
    point clouds; ``on_frame`` sees each frame with them): contributors encode on their
    own hardware, so the timed edge updates then run back to back as on an edge server,
    not interleaved with encoders on this CPU."""
    encoded = []
    for e in encode_frames(model, frames):
        encoded.append(EncodedFrame(without_clouds(e.frame), e.messages))
        if on_frame:
            on_frame(e)
    gc.collect()
    return encoded


def run_policy(
    encoded: list[EncodedFrame],
    config: SimConfig,
    seed: int,
    policy_name: str,
    profile: str = "paper-a10",
    deadline_ms: float = 130.0,
    timing: Timing = "measured",
    on_update: Callable[[UpdateRow], None] | None = None,
    on_result: Callable[[StepResult, Frame], None] | None = None,
    fixed_k: int | None = None,
) -> tuple[list[UpdateRow], dict[str, float]]:
    """One policy of the shipped models over a locale's encoded frames: rows + summary
    (``fixed_k``: the K_cav of a fixed-K policy such as ``occlusion-aware``)."""
    model, predictor = shipped_models(config, seed)
    pipe = build_pipeline(
        model, predictor, policy_name, seed, profile, deadline_ms, timing, fixed_k=fixed_k
    )
    counters: Counter = Counter()
    rows = run_frames(
        pipe,
        encoded,
        AoIModel(),
        np.random.default_rng(seed + 1),
        on_update,
        on_result,
        counters=counters,
    )
    summary = summarize(rows, deadline_ms)
    summary["rejected_messages"] = float(sum(pipe.rejected.values()))
    summary["skipped_cycles"] = float(counters["no_rsu_message"])
    summary["cycles_without_rsu"] = float(pipe.admission.anchor_absent_cycles)
    summary["unsupported_boxes"] = float(pipe.admission.unsupported_boxes)
    return rows, summary


def oracle_for(pipeline: EdgePipeline) -> OracleSelector | None:
    """The pipeline's oracle selector if it was built with one."""
    return pipeline.selector if isinstance(pipeline.selector, OracleSelector) else None


def run_frames(
    pipeline: EdgePipeline,
    frames: Iterable[EncodedFrame],
    aoi: AoIModel,
    rng: np.random.Generator,
    on_update: Callable[[UpdateRow], None] | None = None,
    on_result: Callable[[StepResult, Frame], None] | None = None,
    config: EngineConfig | None = None,
    counters: Counter | None = None,
) -> list[UpdateRow]:
    """Run the edge over encoded frames (:func:`conductor.perception.encoded.encode_frames`)
    through the replay engine; one row per published update. ``counters`` receives the
    engine's skipped cycles by reason."""
    oracle = oracle_for(pipeline)
    engine = ReplayEngine(
        pipeline,
        rng,
        aoi,
        config or EngineConfig(),
        on_frame=oracle.observe if oracle is not None else None,
    )
    half_extent = pipeline.perception.config.grid.half_extent
    rows: list[UpdateRow] = []
    for update in engine.run(frames):
        row = update_row(update, half_extent)
        rows.append(row)
        if on_update:
            on_update(row)
        if on_result:
            on_result(update.result, update.frame)
    if counters is not None:
        counters.update(engine.skipped)
    return rows


def update_row(update: Update, half_extent: float) -> UpdateRow:
    """The logged figures of one update."""
    frame, result, sample = update.frame, update.result, update.aoi
    d, tm = result.decision, result.timings
    recall, occ_recall, _, n_gt, n_occ, n_hidden = centre_recall(
        result.world.tracks.boxes, frame, half_extent
    )
    det_recall, det_occ_recall, det_hidden_recall, _, _, _ = centre_recall(
        result.detections.boxes, frame, half_extent
    )
    return UpdateRow(
        frame=frame.index,
        t=frame.t,
        n_agents=len(frame.agents),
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
        edge_ms=tm.total,
        planned_ms=d.estimated_ms,
        m_hat=d.m_hat,
        m_hat_paper=d.m_hat_paper,
        m_hat_union=d.m_hat_union,
        new_objects=d.objects,
        deadline_ms=d.deadline_ms,
        bound_ms=d.bound_ms,
        cost_error=d.cost_error,
        payload_bytes=len(result.payload),
        aoi_backbone_ms=sample.backbone,
        aoi_uplink_ms=sample.uplink,
        aoi_skew_ms=sample.skew,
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
    dorec = np.array([r.det_occluded_recall for r in rows])
    out = {
        "updates": float(len(rows)),
        "n_agents_mean": float(np.mean([r.n_agents for r in rows])),
        "k_cav_mean": float(np.mean([r.k_cav for r in rows])),
        "edge_mean_ms": float(edge.mean()),
        "edge_p95_ms": float(np.percentile(edge, 95)),
        "edge_over_deadline_pct": 100.0 * float(np.mean(edge > deadline_ms)),
        "aoi_mean_ms": float(aoi.mean()),
        "aoi_p95_ms": float(np.percentile(aoi, 95)),
        "skew_mean_ms": float(np.mean([r.aoi_skew_ms for r in rows])),
        "compliance_pct": 100.0 * float(np.mean(aoi <= bound_ms)),
        "own_bound_compliance_pct": 100.0
        * float(np.mean(aoi <= np.fmin(bound_ms, [r.bound_ms for r in rows]))),
        "deadline_mean_ms": float(np.nanmean([r.deadline_ms for r in rows])),
        "recall": float(np.nansum(rec * gt) / max(gt[np.isfinite(rec)].sum(), 1)),
        "rsu_occluded_recall": float(np.nansum(np.nan_to_num(orec) * occ) / max(occ.sum(), 1)),
        "det_rsu_occluded_recall": float(np.nansum(np.nan_to_num(dorec) * occ) / max(occ.sum(), 1)),
        "tracks_mean": float(np.mean([r.tracks for r in rows])),
        "fresh_mean": float(np.mean([r.fresh for r in rows])),
        "payload_mean_bytes": float(np.mean([r.payload_bytes for r in rows])),
    }
    out.update(estimate_errors(rows))
    return out


def estimate_errors(rows: list[UpdateRow]) -> dict[str, float]:
    """|M̂ − M| p50 / p95 of the adaptive-K plans (the planned estimate with its slack,
    the paper's ρ̄K and the union form, each for the K_cav chosen), over the updates
    that had a plan; empty without any."""
    m = np.array([r.tracks for r in rows], float)
    out: dict[str, float] = {}
    for key in ("m_hat", "m_hat_paper", "m_hat_union"):
        est = np.array([getattr(r, key) for r in rows], float)
        ok = np.isfinite(est)
        if ok.any():
            err = np.abs(est[ok] - m[ok])
            out[f"{key}_err_p50"] = float(np.percentile(err, 50))
            out[f"{key}_err_p95"] = float(np.percentile(err, 95))
    return out
