"""Late fusion's merge, rotated NMS against weighted box fusion, and the edge's box
refinement, side by side in one run.

A synthetic junction: ``--objects`` cars on a grid of lanes (3.5 m apart, 7 m along
a lane), ``--agents`` agents, each detecting every object with probability 0.7, with
its own box error (centre σ ``--sigma`` m, heading σ 3°, a 2 % chance of a box read
backwards) and scores uniform on [0.3, 0.9]; each agent's list NMS'd as a detector's
would be. Per merge and per frame: the time to merge, the merged boxes, the
duplicates (merged boxes beyond the first within 1.5 m of one object), and the
centre error of each object's nearest merged box. ``refine``: a fused map's list (every
object at probability 0.9, centre σ ``--fused-sigma`` m) refined by the same agents'
lists (``perception.box_refine``; its cost is per edge update, with every agent fused).

    python benchmarks/bench_late_merge.py [--frames 200] [--agents 14] [--json F]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from conductor.core.contracts import Detections
from conductor.core.provenance import write_figures
from conductor.perception.box_merge import MERGES, merge_boxes
from conductor.perception.box_refine import refine_boxes
from conductor.perception.nms import rotated_nms

NMS_IOU = 0.15  # the detector's (OpenCOOD's)


def scene(rng: np.random.Generator, n_objects: int) -> np.ndarray:
    lanes = 6
    xy = np.array([(7.0 * (i // lanes), 3.5 * (i % lanes)) for i in range(n_objects)])
    yaw = np.where((np.arange(n_objects) % lanes) < lanes // 2, 0.0, np.pi)
    size = np.tile([4.5, 1.8, 1.5], (n_objects, 1)) * rng.uniform(0.9, 1.1, (n_objects, 1))
    return np.column_stack([xy, np.zeros(n_objects), size, yaw]).astype(np.float32)


def agent_view(
    rng: np.random.Generator, truth: np.ndarray, sigma: float, p_seen: float = 0.7
) -> Detections:
    seen = truth[rng.random(len(truth)) < p_seen].copy()
    seen[:, :2] += rng.normal(0.0, sigma, (len(seen), 2))
    seen[:, 6] += rng.normal(0.0, np.radians(3.0), len(seen))
    seen[:, 6] += np.pi * (rng.random(len(seen)) < 0.02)
    scores = rng.uniform(0.3, 0.9, len(seen)).astype(np.float32)
    keep = rotated_nms(seen, scores, NMS_IOU)
    return Detections(seen[keep], scores[keep], np.zeros(len(keep), np.int8), 0.0)


def quality(merged: Detections, truth: np.ndarray) -> tuple[int, float]:
    """(duplicates, mean centre error of each object's nearest merged box, m)."""
    if len(merged) == 0:
        return 0, float("nan")
    d = np.hypot(*(truth[:, None, :2] - merged.boxes[None, :, :2]).transpose(2, 0, 1))
    near = (d < 1.5).sum(axis=1)
    return int(np.clip(near - 1, 0, None).sum()), float(d.min(axis=1).mean())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--agents", type=int, default=14)
    p.add_argument("--objects", type=int, default=40)
    p.add_argument("--sigma", type=float, default=0.3)
    p.add_argument("--fused-sigma", type=float, default=0.5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    rng = np.random.default_rng(args.seed)
    names = (*MERGES, "fused", "refine")
    stats = {m: {"ms": [], "boxes": [], "duplicates": [], "error_m": []} for m in names}
    for _ in range(args.frames):
        truth = scene(rng, args.objects)
        per_agent = [agent_view(rng, truth, args.sigma) for _ in range(args.agents)]
        for m in MERGES:
            t0 = time.perf_counter()
            merged = merge_boxes(per_agent, NMS_IOU, 0.0, m)  # type: ignore[arg-type]
            stats[m]["ms"].append(1e3 * (time.perf_counter() - t0))
            dup, err = quality(merged, truth)
            stats[m]["boxes"].append(len(merged))
            stats[m]["duplicates"].append(dup)
            stats[m]["error_m"].append(err)
        fused = agent_view(rng, truth, args.fused_sigma, 0.9)
        t0 = time.perf_counter()
        refined = refine_boxes(fused, per_agent)
        stats["refine"]["ms"].append(1e3 * (time.perf_counter() - t0))
        stats["fused"]["ms"].append(0.0)
        for m, out in (("fused", fused), ("refine", refined)):
            dup, err = quality(out, truth)
            stats[m]["boxes"].append(len(out))
            stats[m]["duplicates"].append(dup)
            stats[m]["error_m"].append(err)
    rows = {
        m: {
            "merge_ms_p50": float(np.median(s["ms"])),
            "merge_ms_p95": float(np.percentile(s["ms"], 95)),
            "boxes_per_frame": float(np.mean(s["boxes"])),
            "duplicates_per_frame": float(np.mean(s["duplicates"])),
            "centre_error_m": float(np.nanmean(s["error_m"])),
        }
        for m, s in stats.items()
    }
    print(f"{args.agents} agents × {args.objects} objects, σ {args.sigma} m, {args.frames} frames")
    print(f"{'merge':<6} {'p50 ms':>8} {'p95 ms':>8} {'boxes':>7} {'dups':>6} {'err m':>7}")
    for m, r in rows.items():
        print(
            f"{m:<6} {r['merge_ms_p50']:>8.2f} {r['merge_ms_p95']:>8.2f} "
            f"{r['boxes_per_frame']:>7.1f} {r['duplicates_per_frame']:>6.2f} "
            f"{r['centre_error_m']:>7.3f}"
        )
    ratio = rows["wbf"]["merge_ms_p50"] / rows["nms"]["merge_ms_p50"]
    print(f"wbf / nms merge time (p50): {ratio:.2f}×")
    refine_ratio = rows["refine"]["merge_ms_p50"] / rows["nms"]["merge_ms_p50"]
    print(f"refine / nms merge time (p50): {refine_ratio:.2f}×")
    write_figures(
        args.json,
        {
            "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
            "merges": rows,
            "ratio_p50": ratio,
            "refine_ratio_p50": refine_ratio,
        },
    )


if __name__ == "__main__":
    main()
