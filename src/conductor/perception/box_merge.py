"""Object-level (late) fusion: merging every agent's box list in the locale frame.

Two merges, selectable by name (:data:`MERGES`):

* ``"nms"`` — the field's late fusion (OpenCOOD's ``late`` mode; the paper's LF
  baseline): all agents' boxes pooled, rotated BEV NMS at the detector's IoU (0.15).
  The kept box is whichever agent scored highest, so from one merge to the next the
  box of an object seen by many agents jumps between their estimates (each with its
  own pose error and sense time), and two agents' boxes of one object that overlap
  less than the NMS IoU both survive.
* ``"wbf"`` — weighted box fusion across agents: boxes are clustered greedily in
  score order, a box joining the best-overlapping cluster leader that it overlaps
  above ``iou`` *or* whose centre lies within ``gate_m``, provided the cluster holds no
  box of the same agent yet (an agent's own list is already NMS'd, so two of its boxes
  are two objects). A cluster's box is the score-weighted mean of its members' centres
  and sizes, headings averaged about the leader's (a member pointing the opposite way
  is turned by π first); its class is the leader's. Its score accumulates the
  agents' evidence as a noisy-OR, ``1 − ∏(1 − sᵢ)``: an object two agents report at
  0.3 each scores 0.51, a box one agent alone reports keeps its own score. Clusters
  scoring below ``min_score`` are dropped: every agent's list already holds every
  box above the detector's threshold (0.2), so the union of many agents' lists holds
  every agent's low-score false positives, which one agent's detector or a fused map
  would not publish. ``min_score`` 0 keeps every cluster (for precision–recall
  curves).

Both keep the merged boxes highest score first.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from conductor.core.contracts import Detections
from conductor.core.errors import ConfigError
from conductor.core.geometry import bev_iou, wrap_angle
from conductor.perception.nms import rotated_nms

Merge = Literal["nms", "wbf"]
MERGES: tuple[str, ...] = ("nms", "wbf")
WBF_GATE_M = 1.5  # the detection metric's centre match; adjacent lanes are ≥ 3 m apart
WBF_MIN_SCORE = 0.49  # F1-max cut on dev seeds: decisions/2026-12-21-late-fusion-wbf.md


def merge_boxes(
    per_agent: list[Detections],
    iou: float,
    t_sense: float,
    merge: Merge = "nms",
    gate_m: float = WBF_GATE_M,
    min_score: float = WBF_MIN_SCORE,
) -> Detections:
    """The merged box list of ``per_agent`` (one :class:`Detections` per agent)."""
    if merge not in MERGES:
        raise ConfigError(f"unknown late-fusion merge {merge!r}; choose one of {MERGES}")
    if not per_agent:
        return _empty(t_sense)
    boxes = np.concatenate([d.boxes for d in per_agent])
    scores = np.concatenate([d.scores for d in per_agent])
    labels = np.concatenate([d.labels for d in per_agent])
    if merge == "nms":
        keep = rotated_nms(boxes, scores, iou)
        return Detections(boxes[keep], scores[keep], labels[keep], t_sense)
    agent = np.concatenate([np.full(len(d), k) for k, d in enumerate(per_agent)])
    fused, evidence, kinds = wbf_clusters(boxes, scores, labels, agent, iou, gate_m, min_score)
    return Detections(fused, evidence, kinds, t_sense)


def wbf_clusters(
    boxes: np.ndarray,
    scores: np.ndarray,
    labels: np.ndarray,
    agent: np.ndarray,
    iou: float,
    gate_m: float,
    min_score: float,
    min_views: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The WBF merge of pooled boxes (``agent``: each box's agent index): (boxes float32,
    noisy-OR evidence float32, labels), the clusters whose evidence reaches
    ``min_score`` and that hold boxes of at least ``min_views`` agents, highest first."""
    none = np.zeros((0, 7), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int8)
    if not len(boxes):
        return none
    leaders, members = cluster_across_agents(boxes, scores, agent, iou, gate_m)
    evidence = np.array([1.0 - np.prod(1.0 - scores[m].astype(np.float64)) for m in members])
    views = np.array([m.size for m in members])  # a cluster holds one box per agent
    keep = np.flatnonzero((evidence >= min_score) & (views >= min_views))
    keep = keep[np.argsort(-evidence[keep], kind="stable")]
    if keep.size == 0:
        return none
    fused = np.stack([weighted_box(boxes[members[k]], scores[members[k]]) for k in keep])
    return fused.astype(np.float32), evidence[keep].astype(np.float32), labels[leaders[keep]]


def _empty(t_sense: float) -> Detections:
    return Detections(
        np.zeros((0, 7), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int8), t_sense
    )


def cluster_across_agents(
    boxes: np.ndarray, scores: np.ndarray, agent: np.ndarray, iou: float, gate_m: float
) -> tuple[np.ndarray, list[np.ndarray]]:
    """(leader index per cluster, highest score first; member indices per cluster).

    A box joins the cluster whose leader it overlaps most (BEV IoU > ``iou`` or centre
    distance < ``gate_m``) among those holding no box of its agent; otherwise it leads
    a new cluster.
    """
    order = np.argsort(-scores, kind="stable")
    b = boxes[order]
    overlap = bev_iou(b, b)
    dist = np.hypot(*(b[:, None, :2] - b[None, :, :2]).transpose(2, 0, 1))
    near = (overlap > iou) | (dist < gate_m)
    agents = agent[order]
    n_agents = int(agents.max()) + 1 if len(agents) else 0
    cluster_of = np.full(len(order), -1)
    is_leader = np.zeros(len(order), dtype=bool)
    holds = np.zeros((len(order), n_agents), dtype=bool)  # leader row → agents in it
    # closeness: IoU first, then (for boxes that do not overlap) the nearer centre
    closeness = overlap - 1e-3 * dist
    for i in range(len(order)):
        cand = is_leader & near[:, i] & ~holds[:, agents[i]]
        if cand.any():
            lead = int(np.argmax(np.where(cand, closeness[:, i], -np.inf)))
        else:
            lead = i
            is_leader[i] = True
        cluster_of[i] = lead
        holds[lead, agents[i]] = True
    leads = np.flatnonzero(is_leader)
    members = [order[cluster_of == lead] for lead in leads]
    return order[leads], members


def weighted_box(boxes: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Score-weighted mean box; ``boxes[0]`` (the leader) sets the heading's sense."""
    w = weights.astype(np.float64) / float(weights.sum())
    out = (w[:, None] * boxes[:, :6]).sum(axis=0)
    d = wrap_angle(boxes[:, 6] - boxes[0, 6])
    d = np.where(d > np.pi / 2, d - np.pi, np.where(d < -np.pi / 2, d + np.pi, d))
    yaw = float(wrap_angle(boxes[0, 6] + (w * d).sum()))
    return np.append(out, yaw)
