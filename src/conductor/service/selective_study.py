"""What the selective uplink saves, and what it moves: one locale, two uplink modes.

Both runs drive the same :class:`~conductor.service.edge_core.EdgeCore` the service
runs (gate, jitter buffer, ``EdgePipeline.step``) over the same encoded frames, on a
simulated clock with the radio emulation off and modelled stage times, so the only
difference is what the CAVs send:

- ``full``: every contributor sends its full feature message every cycle;
- ``selective``: a CAV sends its features at frame k only if the world model it last
  heard (the one published ``lag`` cycles earlier; 2 in the live service, where the
  world model of cycle k−1 reaches the CAVs just after they sent frame k) named it in
  ``next_selected_ids``, else its PSM + pose; with no world model yet it fails open.

Figures per mode: uplink bytes per cycle (signed envelopes, as on the wire), K_cav
fused, the selector's choices, and recall of the detections and of the world model's
tracks against ground truth (all, RSU-occluded). Between modes: how often the
selector's choice is the same set, and its mean Jaccard similarity.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from conductor.core.contracts import AgentKind
from conductor.eval.metrics import centre_recall
from conductor.perception import codec
from conductor.perception.encoded import EncodedFrame
from conductor.service.edge_core import EdgeCore, ServiceConfig
from conductor.service.envelope import MsgType, seal
from conductor.service.keys import AgentKey, Keyring


@dataclass(frozen=True)
class ModeRun:
    bytes_per_cycle: list[int]
    k_cav: list[int]
    chosen: list[frozenset[int]]
    fused: list[frozenset[int]]
    recall: list[float]
    occluded_recall: list[float]
    det_recall: list[float]
    det_occluded_recall: list[float]


def run_mode(
    frames: list[EncodedFrame],
    make_pipeline,
    selective: bool,
    lag: int = 2,
    seed: int = 0,
    hold: int = 0,
) -> ModeRun:
    """``hold``: a CAV keeps sending features while any of the ``hold + 1`` newest world
    models it heard named it (the contributor's ``feature_hold_s`` in cycles)."""
    keys = {m.agent_id: AgentKey.generate(m.agent_id) for e in frames for m in e.messages}
    pipeline = make_pipeline()
    core = EdgeCore(
        pipeline, Keyring(tuple(k.verifier() for k in keys.values())), np.random.default_rng(seed),
        ServiceConfig(radio=False),
    )  # fmt: skip
    half = pipeline.perception.config.grid.half_extent
    heard: deque[frozenset[int] | None] = deque([None] * (lag + hold), maxlen=lag + hold)
    out = ModeRun([], [], [], [], [], [], [], [])
    seq = 0
    for enc in frames:
        now = enc.frame.t + core.config.cycle_offset_s
        newest = list(heard)[: hold + 1]  # heard ``lag`` .. ``lag + hold`` cycles ago
        asked = None if newest[-1] is None else frozenset().union(*(a or () for a in newest))
        sent = 0
        for m in enc.messages:
            seq += 1
            full = not selective or m.kind == AgentKind.RSU or asked is None or m.agent_id in asked
            if full:
                msg, mtype = m, MsgType.FEATURES
            else:
                msg = type(m)(m.agent_id, m.kind, m.t_sense, m.pose, codec.psm_only(m.payload))
                mtype = MsgType.PSM_ONLY
            frame = seal(keys[m.agent_id], msg, seq, mtype)
            sent += len(frame)
            core.intake(frame, m.t_sense + 0.02)
        outcome = core.cycle(now)
        out.bytes_per_cycle.append(sent)
        res = outcome.result
        if res is None:
            heard.append(heard[-1])
            continue
        heard.append(frozenset(int(i) for i in res.world.next_selected_ids))
        out.k_cav.append(res.decision.k_cav)
        out.chosen.append(frozenset(res.decision.requested_ids))
        out.fused.append(frozenset(res.decision.selected_ids[1:]))
        r, occ, *_ = centre_recall(res.world.tracks.boxes, enc.frame, half)
        dr, docc, *_ = centre_recall(res.detections.boxes, enc.frame, half)
        out.recall.append(r)
        out.occluded_recall.append(occ)
        out.det_recall.append(dr)
        out.det_occluded_recall.append(docc)
    return out


def _mean(values) -> float:
    a = np.asarray(values, float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else math.nan


def compare(
    frames: list[EncodedFrame], make_pipeline, lag: int = 2, seed: int = 0, hold: int = 0
) -> dict:
    full = run_mode(frames, make_pipeline, False, lag, seed)
    sel = run_mode(frames, make_pipeline, True, lag, seed, hold)
    n = min(len(full.chosen), len(sel.chosen))
    same = [full.chosen[i] == sel.chosen[i] for i in range(n)]
    jac = [
        len(full.chosen[i] & sel.chosen[i]) / len(full.chosen[i] | sel.chosen[i])
        if full.chosen[i] | sel.chosen[i]
        else 1.0
        for i in range(n)
    ]
    fused_share = [
        len(sel.fused[i]) / len(sel.chosen[i]) if sel.chosen[i] else 1.0 for i in range(n)
    ]

    def figures(run: ModeRun) -> dict:
        return {
            "uplink_bytes_per_cycle": _mean(run.bytes_per_cycle),
            "k_cav_mean": _mean(run.k_cav),
            "chosen_mean": _mean([len(c) for c in run.chosen]),
            "recall": _mean(run.recall),
            "rsu_occluded_recall": _mean(run.occluded_recall),
            "det_recall": _mean(run.det_recall),
            "det_rsu_occluded_recall": _mean(run.det_occluded_recall),
        }

    f, s = figures(full), figures(sel)
    return {
        "full": f,
        "selective": s,
        "bytes_saved_share": 1.0 - s["uplink_bytes_per_cycle"] / f["uplink_bytes_per_cycle"],
        "same_choice_share": _mean(same),
        "choice_jaccard_mean": _mean(jac),
        "chosen_fused_share": _mean(fused_share),
        "updates": n,
        "lag_cycles": lag,
        "hold_cycles": hold,
    }
