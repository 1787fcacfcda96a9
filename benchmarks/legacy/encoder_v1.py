"""The agent encoder's two steps as they were before the twenty-fifth session, kept
for ``bench_encoder.py``: the pillar net's masked max over every padded point, and
head decoding that took the argmax over the whole map before indexing."""

from __future__ import annotations

import numpy as np
import torch

from conductor.perception import anchors as anchor_ops
from conductor.perception.model import WorldFusion
from conductor.perception.networks import PillarFeatureNet
from conductor.perception.nms import rotated_nms


def pfn_forward(pfn: PillarFeatureNet, features: torch.Tensor, counts: torch.Tensor):
    p, t, _ = features.shape
    x = pfn.linear(features.reshape(p * t, -1))
    x = torch.relu(pfn.norm(x)).reshape(p, t, -1)
    valid = torch.arange(t)[None, :] < counts[:, None]
    x = x.masked_fill(~valid[..., None], 0.0)
    return x.max(dim=1).values


def decode_boxes(model: WorldFusion, heads: dict) -> tuple[np.ndarray, np.ndarray]:
    cfg = model.config
    scores = torch.sigmoid(heads["cls"][0]).numpy().reshape(-1)
    keep = np.nonzero(scores > cfg.score_threshold)[0]
    if keep.size > 4 * cfg.max_detections:
        keep = keep[np.argsort(-scores[keep])[: 4 * cfg.max_detections]]
    reg = heads["reg"][0].permute(0, 2, 3, 1).numpy().reshape(-1, 7)[keep]
    direction = heads["dir"][0].argmax(dim=1).numpy().reshape(-1)[keep]
    kind = heads["kind"][0].argmax(dim=1).numpy().reshape(-1)[keep]
    boxes = anchor_ops.decode(reg, model._anchors.reshape(-1, 7)[keep], direction)
    kept = rotated_nms(boxes, scores[keep], cfg.nms_iou)[: cfg.max_detections]
    return boxes[kept], kind[kept]
