"""Rotated BEV non-maximum suppression without per-box Python loops.

Cluster-NMS: with boxes sorted by score and B the strictly upper-triangular IoU
matrix, a box is kept when no *kept* higher-scored box overlaps it above the
threshold. Iterating "kept = max over kept suppressors < thr" converges to exactly
the greedy NMS result, in a handful of matrix steps for typical scenes.
"""

from __future__ import annotations

import numpy as np

from conductor.core.geometry import bev_iou, bev_iou_upper


def rotated_nms(
    boxes: np.ndarray, scores: np.ndarray, iou_threshold: float, max_boxes: int = 1000
) -> np.ndarray:
    """Indices of the kept boxes, highest score first (identical to greedy NMS)."""
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(-scores, kind="stable")[:max_boxes]
    return order[kept_by_cluster(bev_iou_upper(boxes[order]), iou_threshold)]


def kept_by_cluster(upper: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Which of N score-sorted boxes greedy NMS keeps, from ``upper``: their (N, N) IoUs
    above the diagonal (0 elsewhere)."""
    keep = np.ones(len(upper), dtype=bool)
    for _ in range(len(upper)):
        suppressed = (upper * keep[:, None]).max(axis=0, initial=0.0) > iou_threshold
        new_keep = ~suppressed
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    return keep


def greedy_nms_reference(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """The textbook per-box loop, kept to check :func:`rotated_nms` in tests."""
    order = list(np.argsort(-scores, kind="stable"))
    iou = bev_iou(boxes, boxes)
    kept: list[int] = []
    while order:
        i = order.pop(0)
        kept.append(i)
        order = [j for j in order if iou[i, j] <= iou_threshold]
    return np.asarray(kept, dtype=np.int64)
