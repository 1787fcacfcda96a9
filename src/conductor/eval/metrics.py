"""Per-update recall of boxes against the simulator's ground truth (1.5 m centre match)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from conductor.core.contracts import Frame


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
