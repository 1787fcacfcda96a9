"""Choosing the fusion's confidence weight β on validation frames, after training.

Training fuses the RSU and at most ``TrainConfig.max_cavs`` CAVs, so the learned β
sees little of what happens when every CAV of a locale is fused: an object that one
CAV sees is averaged with the empty features of all the others. β is therefore set
after training, from a few candidates (the learned value among them), by AP@0.5 of
the RSU + every-CAV fusion on validation frames: traffic seeds that neither train
(1–49) nor report results (≥ 100). AP is the criterion, not an occlusion metric, so
the choice cannot trade precision away for the figures it is later judged on.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import torch

from conductor.core.contracts import Frame
from conductor.eval.detection import DetectionAccumulator
from conductor.eval.detection_eval import ground_truth
from conductor.perception.model import WorldFusion

CALIBRATION_SEEDS = (50, 51)  # locale-b traffic seeds, between training and held-out
CANDIDATES = (0.0, 0.5, 1.0, 2.0)


@dataclass(frozen=True)
class Calibration:
    chosen: float
    learned: float
    ap50: dict[float, float]  # candidate β -> AP@0.5 of RSU + all CAVs
    frames: int


@torch.no_grad()
def calibrate_confidence_weight(
    model: WorldFusion,
    frames: Iterable[Frame],
    candidates: tuple[float, ...] = CANDIDATES,
    min_points: int = 3,
    on_frame: Callable[[], None] | None = None,
) -> Calibration:
    """Set ``model.confidence_weight`` to the candidate (or learned value) of best AP@0.5.

    Ties go to the smaller β (closer to plain attention).
    """
    learned = float(model.confidence_weight.detach())
    betas = sorted({round(learned, 4), *candidates})
    acc = {b: DetectionAccumulator() for b in betas}
    n = 0
    try:
        for frame in frames:
            n += 1
            messages = [model.message_of(s)[0] for s in frame.agents]
            decoded = [model.decode(m.payload) for m in messages]
            poses = [m.pose for m in messages]
            gt = ground_truth(frame, model, min_points)
            for b in betas:
                model.confidence_weight.fill_(b)
                det = model.detect(model.fuse_decoded(decoded, poses, poses[0]), poses[0], frame.t)
                acc[b].add(det.boxes, det.scores, *gt)
            if on_frame:
                on_frame()
    finally:
        model.confidence_weight.fill_(learned)
    if n == 0:
        raise ValueError("calibration needs at least one frame")
    ap = {b: acc[b].average_precision(0.5) for b in betas}
    chosen = max(betas, key=lambda b: (ap[b], -b))
    model.confidence_weight.fill_(chosen)
    return Calibration(chosen, learned, ap, n)


def calibrate_on_validation(
    model: WorldFusion,
    seconds: float = 3.0,
    on_frame: Callable[[], None] | None = None,
    world: str = "ideal",
) -> dict:
    """Choose β on locale-b's calibration seeds; the record the weights' metadata keeps."""
    from conductor.perception.dataset import simulated_frames, validation_runs

    runs = validation_runs("locale-b", CALIBRATION_SEEDS, seconds, world)
    _, frames = simulated_frames(runs)
    cal = calibrate_confidence_weight(model, frames, on_frame=on_frame)
    return {
        "chosen": cal.chosen,
        "learned": cal.learned,
        "ap50": {f"{b:g}": ap for b, ap in cal.ap50.items()},
        "frames": cal.frames,
        "seeds": list(CALIBRATION_SEEDS),
        "world": world,
    }
