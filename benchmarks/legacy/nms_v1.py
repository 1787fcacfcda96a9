"""Rotated NMS as the forty-second session shipped it, kept for ``bench_nms.py``:
the whole IoU matrix of the candidates, of which NMS reads the part above the
diagonal (today's computes only that part, ``core.geometry.bev_iou_upper``); the
keep loop is today's."""

from __future__ import annotations

import numpy as np

from conductor.core.geometry import bev_iou
from conductor.perception.nms import kept_by_cluster


def rotated_nms(
    boxes: np.ndarray, scores: np.ndarray, iou_threshold: float, max_boxes: int = 1000
) -> np.ndarray:
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(-scores, kind="stable")[:max_boxes]
    b = boxes[order]
    return order[kept_by_cluster(np.triu(bev_iou(b, b), k=1), iou_threshold)]
