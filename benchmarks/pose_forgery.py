"""Pose forgery: how often the edge's pose check refuses an honest CAV, and how often it
catches a forged pose (``conductor.edge.pose_check``; issue #22's threat model).

Per frame every agent encodes its sweep with the shipped weights (the real codec);
each CAV's message is then checked against the RSU's under its reported pose
(honest: the truth in the ideal world, its own localization estimate in the realistic
one) and under forged poses: shifted by each ``--shifts`` distance in a direction
drawn per (frame, CAV), or turned by each ``--yaws`` angle about its position. A
verdict per case: consistent, inconsistent (refused at the edge) or unverifiable
(too few objects shared with the RSU to tell; fused unchecked).

    python benchmarks/pose_forgery.py --preset locale-b --seeds 50,51 --json out.json

Prints one table (share of CAV messages by verdict, per case) and writes it as JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from conductor.core.geometry import pose_matrix
from conductor.core.threads import set_compute_threads
from conductor.edge.pose_check import PoseCheckConfig, PoseVerdict, check_pose, objects_of
from conductor.perception.dataset import simulated_frames, validation_runs
from conductor.perception.model import WorldFusion, weights_for


def forged(pose: np.ndarray, shift: np.ndarray, yaw: float) -> np.ndarray:
    """``pose`` moved by ``shift`` (locale x, y) and turned by ``yaw`` about itself."""
    out = pose.copy()
    out[:3, :3] = pose_matrix(0.0, 0.0, 0.0, yaw)[:3, :3] @ pose[:3, :3]
    out[:2, 3] += shift
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="locale-b")
    p.add_argument("--seeds", default="50,51", help="traffic seeds (dev: 50-51)")
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--world", default="ideal", choices=("ideal", "realistic"))
    p.add_argument("--shifts", default="1,2,3,5,8", help="forged shifts, metres")
    p.add_argument("--yaws", default="3,6,10", help="forged turns, degrees")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None)
    a = p.parse_args()
    set_compute_threads(a.threads)
    model = WorldFusion.load(weights_for(a.world))
    grid = model.config.grid
    cfg = PoseCheckConfig()
    seeds = tuple(int(s) for s in a.seeds.split(","))
    cases = ["honest"] + [f"shift {s} m" for s in a.shifts.split(",")]
    cases += [f"yaw {y}°" for y in a.yaws.split(",")]
    counts = {c: Counter() for c in cases}
    shared: list[int] = []
    rng = np.random.default_rng(0)
    _, frames = simulated_frames(validation_runs(a.preset, seeds, a.seconds, a.world))
    t0, n_frames = time.time(), 0
    with torch.inference_mode():
        for frame in frames:
            messages = [model.message_of(s)[0] for s in frame.agents]
            decoded = [model.decode(m.payload) for m in messages]
            rsu = objects_of(decoded[0], messages[0].pose, grid, cfg.confident)
            for d, m in zip(decoded[1:], messages[1:], strict=True):
                angle = rng.uniform(0.0, 2 * np.pi)
                direction = np.array([np.cos(angle), np.sin(angle)])
                for case in cases:
                    if case == "honest":
                        pose = m.pose
                    elif case.startswith("shift"):
                        pose = forged(m.pose, float(case.split()[1]) * direction, 0.0)
                    else:
                        sign = 1.0 if angle < np.pi else -1.0
                        yaw = np.radians(float(case.split()[1].rstrip("°"))) * sign
                        pose = forged(m.pose, np.zeros(2), yaw)
                    result = check_pose(rsu, objects_of(d, pose, grid, cfg.confident), cfg)
                    counts[case][result.verdict.value] += 1
                    if case == "honest":
                        shared.append(result.claimed_matches)
            n_frames += 1
            print(f"frame {n_frames} ({time.time() - t0:.0f} s)", flush=True)
    verdicts = [v.value for v in PoseVerdict]
    rows = []
    for case in cases:
        total = sum(counts[case].values())
        rows.append(
            {"case": case, "messages": total}
            | {v: counts[case][v] / total if total else float("nan") for v in verdicts}
        )
    table = Table(title=f"pose check, {a.preset} seeds {a.seeds}, {a.world} world")
    for col in ("case", "messages", *verdicts):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(r["case"], str(r["messages"]), *(f"{r[v]:.3f}" for v in verdicts))
    Console().print(table)
    out = {
        "preset": a.preset,
        "seeds": list(seeds),
        "seconds": a.seconds,
        "world": a.world,
        "frames": n_frames,
        "config": cfg.__dict__,
        "honest_shared_objects_p50": float(np.median(shared)) if shared else float("nan"),
        "rows": rows,
    }
    print(f"honest CAVs: median {out['honest_shared_objects_p50']:.0f} objects shared with the RSU")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
