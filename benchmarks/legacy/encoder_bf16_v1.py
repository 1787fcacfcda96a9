"""The contributor backbone's bf16 branch as the thirty-fifth session shipped it, kept
for ``bench_encoder_dtype.py``: an NCHW canvas copied to channels-last for the
backbone, and its output copied twice on the way back to fp32 NCHW (the branch now
scatters straight into channels-last memory and copies once)."""

from __future__ import annotations

import numpy as np
import torch

from conductor.perception.model import WorldFusion
from conductor.perception.networks import scatter


def encode_batch(model: WorldFusion, pillars) -> torch.Tensor:
    feats = torch.from_numpy(np.concatenate([p.features for p in pillars]))
    counts = torch.from_numpy(np.concatenate([p.counts for p in pillars]))
    pf = model.pfn(feats, counts)
    size, canvases, start = model.config.grid.size, [], 0
    for p in pillars:
        canvases.append(scatter(pf[start : start + len(p)], torch.from_numpy(p.cells), size))
        start += len(p)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model.backbone(torch.stack(canvases).contiguous(memory_format=torch.channels_last))
    return out.float().contiguous()
