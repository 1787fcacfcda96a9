"""Refining the fused map's boxes by the contributors' own boxes (issue #19).

The fused map and the contributors' own detectors are good at different things. On
junctions the model never saw, the fused map recalls more of what the RSU cannot see
and ranks its detections better at low IoU, but its box head localises worse than the
average of every agent's own box of an object (``late-wbf``; ``docs/models.md``, "Late
fusion by weighted box fusion": AP@0.7 0.253 against 0.477 on the fresh junctions).

:func:`refine_boxes` keeps the fused map's decision (which boxes, their classes) and
moves each box's geometry to a weighted mean of itself and the boxes the contributors'
own detectors report for the same object:

* fused boxes are taken highest score first; each takes from every agent the one box
  that matches it best (BEV IoU above ``iou``, or centre within ``gate_m``; IoU first,
  then the nearer centre) among that agent's boxes no higher-scoring fused box took;
* the refined box is the weighted mean of the fused box (weight ``fused_weight`` × its
  score) and its members (each weighted by its own score), sizes and centres averaged,
  headings about the fused box's (a member reading the axis backwards turned by π
  first; :func:`~conductor.perception.box_merge.weighted_box`);
* a fused box no agent reports keeps its own geometry and score. The refinement never
  drops a box, and adds none unless ``add_unmatched`` asks it to: the centre-match
  recall is the fused map's;
* its score (``score="noisy-or"``, the default) accumulates the evidence of every view,
  1 − (1 − s_fused)·∏(1 − s_member), as late-wbf's does, so the boxes that more views
  support, which are the better localised, rank first; ``"fused"`` keeps the fused
  map's score.

Every choice (the fused box's weight 1, the match at IoU 0.15 or 1.5 m, no score floor
for members, the noisy-OR score, no added boxes) was made on dev runs
(``benchmarks/box_refine_dev.py``; decisions/2026-12-25-box-refinement.md).

The agents' boxes are each contributor's detection heads on its own features, decoded
in the locale frame with the pose it reported: the boxes late fusion pools.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from conductor.core.contracts import Detections
from conductor.core.errors import ConfigError
from conductor.core.geometry import bev_iou
from conductor.perception.box_merge import WBF_GATE_M, wbf_clusters, weighted_box

SCORES = ("fused", "noisy-or")


@dataclass(frozen=True)
class RefineConfig:
    # weight of the fused box, relative to its score; members weigh their own scores
    fused_weight: float = 1.0
    iou: float = 0.15  # the detector's NMS IoU: boxes that overlap this much are one object
    gate_m: float = WBF_GATE_M  # or centres this close (the detection metric's match)
    min_member_score: float = 0.0  # agents' boxes below this never move a fused box
    # "noisy-or": a box the agents also report scores 1 − (1 − s_fused)·∏(1 − s_member),
    # so boxes more views support rank first; "fused": every box keeps the fused score
    score: str = "noisy-or"
    # None: never add a box. A number: also publish the agents' boxes that lie near no
    # fused box, merged as late-wbf merges them, where their noisy-OR evidence reaches
    # it (box_merge.WBF_MIN_SCORE is late-wbf's own cut): the objects a contributor's
    # detector holds and the fused map lost (decisions/2026-12-24-grid-lattice.md)
    add_unmatched: float | None = None

    def __post_init__(self) -> None:
        cut = self.add_unmatched
        if cut is not None and not (np.isfinite(cut) and 0 <= cut <= 1):
            raise ConfigError(f"RefineConfig.add_unmatched must be None or in [0, 1], got {cut}")
        if self.score not in SCORES:
            raise ConfigError(f"RefineConfig.score must be one of {SCORES}, not {self.score!r}")
        for name in ("fused_weight", "iou", "gate_m", "min_member_score"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f"RefineConfig.{name} must be finite and ≥ 0, got {value}")


def refine_boxes(
    fused: Detections, per_agent: list[Detections], cfg: RefineConfig = RefineConfig()
) -> Detections:
    """``fused`` with each box moved towards the agents' boxes of the same object (and,
    with ``cfg.add_unmatched``, the agents' confident objects it does not hold)."""
    if not per_agent or (not len(fused) and cfg.add_unmatched is None):
        return fused
    boxes = np.concatenate([d.boxes for d in per_agent]).astype(np.float64)
    scores = np.concatenate([d.scores for d in per_agent]).astype(np.float64)
    labels = np.concatenate([d.labels for d in per_agent])
    agent = np.concatenate([np.full(len(d), k) for k, d in enumerate(per_agent)])
    usable = scores >= cfg.min_member_score
    boxes, scores, labels, agent = boxes[usable], scores[usable], labels[usable], agent[usable]
    if not len(boxes):
        return fused
    f_boxes = fused.boxes.astype(np.float64)
    overlap = bev_iou(f_boxes, boxes)
    dist = np.hypot(
        f_boxes[:, None, 0] - boxes[None, :, 0], f_boxes[:, None, 1] - boxes[None, :, 1]
    )
    # closeness: IoU first, then (for boxes that do not overlap) the nearer centre
    closeness = np.where((overlap > cfg.iou) | (dist < cfg.gate_m), overlap - 1e-3 * dist, -np.inf)
    out, out_scores = _moved(fused, f_boxes, boxes, scores, agent, closeness, cfg)
    out_labels = fused.labels
    if cfg.add_unmatched is not None:
        # agents' boxes near no fused box: objects the fused map does not hold
        free = ~np.isfinite(closeness).any(axis=0)
        extra, extra_scores, extra_labels = wbf_clusters(
            boxes[free], scores[free], labels[free], agent[free],
            cfg.iou, cfg.gate_m, cfg.add_unmatched,
        )  # fmt: skip
        if len(extra):
            out = np.concatenate([out, extra])
            out_scores = np.concatenate([out_scores, extra_scores])
            out_labels = np.concatenate([out_labels, extra_labels])
            order = np.argsort(-out_scores, kind="stable")
            out, out_scores, out_labels = out[order], out_scores[order], out_labels[order]
    return Detections(out, out_scores, out_labels, fused.t_sense)


def _moved(
    fused: Detections,
    f_boxes: np.ndarray,
    boxes: np.ndarray,
    scores: np.ndarray,
    agent: np.ndarray,
    closeness: np.ndarray,
    cfg: RefineConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """The fused boxes and scores, each box moved towards its members (at most one box
    per agent, taken highest fused score first)."""
    out = fused.boxes.copy()
    out_scores = fused.scores.copy()
    if not len(fused):
        return out, out_scores
    # agent rows padded to one length: slot[a, j] is the j-th box of agent a, or -1
    agents, counts = np.unique(agent, return_counts=True)
    slot = np.full((agents.size, int(counts.max())), -1)
    for row, a in enumerate(agents):
        idx = np.flatnonzero(agent == a)
        slot[row, : idx.size] = idx
    padded = slot >= 0
    taken = np.zeros(len(boxes), dtype=bool)
    rows = np.arange(agents.size)
    for i in np.argsort(-fused.scores, kind="stable"):
        near = np.where(taken, -np.inf, closeness[i])
        per_slot = np.where(padded, near[np.maximum(slot, 0)], -np.inf)
        best = per_slot.argmax(axis=1)
        found = np.isfinite(per_slot[rows, best])
        members = slot[rows[found], best[found]]
        if not members.size:
            continue
        taken[members] = True
        group = np.concatenate([f_boxes[i : i + 1], boxes[members]])
        weights = np.concatenate([[cfg.fused_weight * float(fused.scores[i])], scores[members]])
        out[i] = weighted_box(group, weights).astype(out.dtype)
        if cfg.score == "noisy-or":
            doubt = (1.0 - float(fused.scores[i])) * float(np.prod(1.0 - scores[members]))
            out_scores[i] = np.float32(1.0 - doubt)
    return out, out_scores
