"""Rotated NMS as the forty-second session shipped it, kept for ``bench_pillars.py``:
the whole IoU matrix of the candidates, of which NMS reads the part above the
diagonal (today's computes only that part, ``core.geometry.bev_iou_upper``)."""

from __future__ import annotations

import numpy as np

from conductor.core.geometry import bev_iou


def rotated_nms(
    boxes: np.ndarray, scores: np.ndarray, iou_threshold: float, max_boxes: int = 1000
) -> np.ndarray:
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(-scores, kind="stable")[:max_boxes]
    b = boxes[order]
    upper = np.triu(bev_iou(b, b), k=1)
    keep = np.ones(len(order), dtype=bool)
    for _ in range(len(order)):
        suppressed = (upper * keep[:, None]).max(axis=0, initial=0.0) > iou_threshold
        new_keep = ~suppressed
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    return order[keep]
