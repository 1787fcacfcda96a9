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
  drops a box;
* with ``add_unmatched`` (``--box-refine add``; off by default), the agents' boxes that
  lie near no fused box are merged as late-wbf merges them, and the clusters whose
  evidence reaches it (late-wbf's own publish cut) are published too: objects a
  contributor's detector holds and the fused map lost;
* its score (``score="noisy-or"``, the default) accumulates the evidence of every view,
  1 − (1 − s_fused)·∏(1 − s_member), as late-wbf's does, so the boxes that more views
  support, which are the better localised, rank first; ``"fused"`` keeps the fused
  map's score.

Every choice (the fused box's weight 1, the match at IoU 0.15 or 1.5 m, no score floor
for members, the noisy-OR score, no added boxes by default) was made on dev runs
(``benchmarks/box_refine_dev.py``; decisions/2026-12-25-box-refinement.md, and
decisions/2026-12-25-eval-region.md for the added boxes: better detection once scored
on the grid, but a duplicate threat track on a closed-loop dev run).

The agents' boxes are each contributor's detection heads on its own features, decoded
in the locale frame with the pose it reported: the boxes late fusion pools.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from conductor.core.contracts import Detections
from conductor.core.errors import ConfigError
from conductor.core.geometry import bev_iou
from conductor.perception.box_merge import WBF_GATE_M, WBF_MIN_SCORE, wbf_clusters, weighted_box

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
    # None (the default): never add a box. A number: also publish the agents' boxes that
    # lie near no fused box, merged as late-wbf merges them, where their noisy-OR
    # evidence reaches it (``--box-refine add``: box_merge.WBF_MIN_SCORE, late-wbf's own
    # cut): the objects a contributor's detector holds and the fused map lost
    # (decisions/2026-12-24-grid-lattice.md, decisions/2026-12-25-eval-region.md)
    add_unmatched: float | None = None
    # with add_unmatched: an added object needs boxes from this many agents (2: one
    # agent's phantom is never published; decisions/2026-12-25-eval-region.md)
    add_min_views: int = 1
    # with add_unmatched: an agent's box is a new object only if it overlaps no fused box
    # and lies farther from every one than add_gate_m plus the way a vehicle at
    # add_speed_mps (50 km/h, the urban limit, rounded up) goes in its message's age. The
    # agents' boxes of a partly seen vehicle scatter by more than the match gate (1.5 m),
    # and a box of a moving object in an older message is that object, not a second one
    # (decisions/2026-12-25-eval-region.md). None: the match gate.
    add_gate_m: float | None = 3.0
    add_speed_mps: float = 15.0

    def __post_init__(self) -> None:
        cut = self.add_unmatched
        if cut is not None and not (np.isfinite(cut) and 0 <= cut <= 1):
            raise ConfigError(f"RefineConfig.add_unmatched must be None or in [0, 1], got {cut}")
        gate = self.add_gate_m
        if gate is not None and not (np.isfinite(gate) and gate >= 0):
            raise ConfigError(f"RefineConfig.add_gate_m must be None or finite ≥ 0, got {gate}")
        if isinstance(self.add_min_views, bool) or not isinstance(self.add_min_views, int):
            raise ConfigError(
                f"RefineConfig.add_min_views must be an int, got {self.add_min_views!r}"
            )
        if self.add_min_views < 1:
            raise ConfigError(f"RefineConfig.add_min_views must be ≥ 1, got {self.add_min_views}")
        if self.score not in SCORES:
            raise ConfigError(f"RefineConfig.score must be one of {SCORES}, not {self.score!r}")
        for name in ("fused_weight", "iou", "gate_m", "min_member_score", "add_speed_mps"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f"RefineConfig.{name} must be finite and ≥ 0, got {value}")


# ``--box-refine add``: also the agents' objects the fused map lacks, where their
# evidence reaches late-wbf's own publish cut
ADD_RULE = RefineConfig(add_unmatched=WBF_MIN_SCORE)
# ``--box-refine``: "on", the default rule (moves the fused boxes, adds none); "add";
# "off", the fused map's own boxes, as the paper.
RULES: dict[str, RefineConfig | None] = {"on": RefineConfig(), "add": ADD_RULE, "off": None}
BOX_REFINES = tuple(RULES)


def refine_boxes(
    fused: Detections,
    per_agent: list[Detections],
    cfg: RefineConfig = RefineConfig(),
    ages_s: Sequence[float] | None = None,
) -> Detections:
    """``fused`` with each box moved towards the agents' boxes of the same object (and,
    with ``cfg.add_unmatched``, the agents' confident objects it does not hold).

    ``ages_s``: how much older (or newer) each agent's message is than ``fused``'s
    represent time, seconds (default 0 each): the added objects' duplicate gate grows
    with it (``RefineConfig.add_speed_mps``)."""
    if not per_agent or (not len(fused) and cfg.add_unmatched is None):
        return fused
    ages = np.zeros(len(per_agent)) if ages_s is None else np.abs(np.asarray(ages_s, float))
    if ages.shape != (len(per_agent),) or not np.all(np.isfinite(ages)):
        raise ConfigError(f"refine_boxes: ages_s must be {len(per_agent)} finite numbers")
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
        # agents' boxes near no fused box, even allowing for how far the object may have
        # moved in the message's age: objects the fused map does not hold
        gate = cfg.gate_m if cfg.add_gate_m is None else cfg.add_gate_m
        reach = gate + cfg.add_speed_mps * ages[agent]
        free = ~((overlap > cfg.iou) | (dist < reach[None, :])).any(axis=0)
        extra, extra_scores, extra_labels = wbf_clusters(
            boxes[free], scores[free], labels[free], agent[free],
            cfg.iou, cfg.gate_m, cfg.add_unmatched, cfg.add_min_views,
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


def refine_mode(mode: str) -> RefineConfig | None:
    """The refinement ``--box-refine`` names (:data:`BOX_REFINES`); None for "off"."""
    if mode not in RULES:
        raise ConfigError(f"box refinement must be one of {', '.join(RULES)}, not {mode!r}")
    return RULES[mode]
