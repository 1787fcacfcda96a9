"""A contributor's own boxes per sweep: rotated NMS and the boxes decoded once, against
how the forty-second session did it, side by side on the same sweeps.

Two parts, both on the shipped perception's heads of real closed-loop sweeps (LTAP/OD
occluded-12, the queued CAVs and the RSU, ``--frames`` frames 0.5 s apart):

- rotated NMS over each sweep's candidate boxes: today's (only the IoUs above the
  diagonal, ``core.geometry.bev_iou_upper``) against ``legacy/nms_v1.py`` (the whole
  IoU matrix); median ms per sweep, the ratio, and whether both keep the same boxes;
- a closed-loop sweep's boxes after its uplink message: ``agent_detections`` (reusing the
  boxes ``message`` decoded for the uplink) against ``decode_heads`` (decoding the heads
  a second time, as the sweep memo did); ms per sweep, the ratio, identical or not.

    python benchmarks/bench_nms.py [--frames 4] [--seed 100] [--json FILE]

Nothing is tuned on it; seed 100 is a closed-loop report seed, used only for timing.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from conductor.closedloop.runner import staged
from conductor.closedloop.scenarios import ltap
from conductor.closedloop.sensing import sense, shipped_encoder
from conductor.core.provenance import write_figures
from conductor.core.threads import set_compute_threads
from conductor.perception import anchors as anchor_ops
from conductor.perception.nms import rotated_nms
from legacy import nms_v1  # type: ignore[import-not-found]


def candidates(model, heads) -> tuple[np.ndarray, np.ndarray]:
    """The boxes and scores NMS runs on in ``WorldFusion.local_detections``."""
    cfg = model.config
    scores = torch.sigmoid(heads["cls"][0]).numpy().reshape(-1)
    keep = np.nonzero(scores > cfg.score_threshold)[0]
    if keep.size > 4 * cfg.max_detections:
        keep = keep[np.argsort(-scores[keep])[: 4 * cfg.max_detections]]
    a, h, w = heads["cls"][0].shape
    anchor, cell = torch.from_numpy(keep // (h * w)), torch.from_numpy(keep % (h * w))
    reg = heads["reg"][0].reshape(a, 7, h * w)[anchor, :, cell].numpy()
    direction = heads["dir"][0].reshape(a, 2, h * w)[anchor, :, cell].argmax(dim=1).numpy()
    boxes = anchor_ops.decode(reg, model.anchors.reshape(-1, 7)[keep], direction)
    return boxes, scores[keep]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=4)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", help="also write the figures as JSON here")
    args = parser.parse_args()
    set_compute_threads(args.threads)
    scenario = ltap("occluded", 12, args.seed)
    encoder = shipped_encoder(scenario)
    model = encoder.model
    sim, _, _ = staged(scenario, 40.0)
    scans = []
    for _ in range(args.frames):
        scans += list(sense(sim).agents)
        for _ in range(10):
            sim.traffic.step()
    times: dict[str, list[float]] = {k: [] for k in ("nms", "nms_v1", "once", "twice")}
    same_nms = same_boxes = True
    n_candidates = []
    with torch.inference_mode():
        for scan in scans:
            message, out = model.message_of(scan)
            boxes, scores = candidates(model, out.heads)
            n_candidates.append(len(boxes))
            for key, fn in (("nms", rotated_nms), ("nms_v1", nms_v1.rotated_nms)):
                t0 = time.perf_counter()
                kept = fn(boxes, scores, model.config.nms_iou)
                times[key].append((time.perf_counter() - t0) * 1e3)
                if key == "nms":
                    first = kept
            same_nms &= bool(np.array_equal(first, kept))
            t0 = time.perf_counter()
            once = model.agent_detections(out, message.pose, message.t_sense)
            times["once"].append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            twice = model.decode_heads(out.heads, message.pose, message.t_sense)
            times["twice"].append((time.perf_counter() - t0) * 1e3)
            same_boxes &= bool(np.array_equal(once.boxes, twice.boxes))
    median = {k: statistics.median(v) for k, v in times.items()}
    rows = {
        "sweeps": len(scans),
        "candidates_median": statistics.median(n_candidates),
        "nms_ms_median": median["nms"],
        "nms_v1_ms_median": median["nms_v1"],
        "nms_speedup": median["nms_v1"] / median["nms"],
        "nms_same_boxes": same_nms,
        "own_boxes_reused_ms_median": median["once"],
        "own_boxes_decoded_again_ms_median": median["twice"],
        "own_boxes_saving_ms": median["twice"] - median["once"],
        "own_boxes_identical": same_boxes,
    }
    for key, value in rows.items():
        print(f"{key:>34}: {value:.3f}" if isinstance(value, float) else f"{key:>34}: {value}")
    write_figures(args.json, rows)


if __name__ == "__main__":
    main()
