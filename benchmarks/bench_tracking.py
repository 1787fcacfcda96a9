"""Batched vs per-track AB3DMOT: whole-tracker update time at 10 … 100 tracks.

Both trackers get the same synthetic detections (objects moving in a 160 m square,
σ 0.2 m noise, 10 % missed, 1 false positive per frame) and produce the same tracks
(checked here too); the ratio of their median update times is the speed-up.

Usage: python benchmarks/bench_tracking.py [--frames N] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from conductor.core.provenance import write_figures
from conductor.tracking.reference import ReferenceTracker
from conductor.tracking.tracker import BatchedTracker

COUNTS = (10, 20, 40, 60, 100)


def scene(n: int, frames: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    # Objects on a lattice with jitter so that boxes never overlap.
    side = int(np.ceil(np.sqrt(n)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    start = (grid - side / 2) * 12.0 + rng.uniform(-2, 2, (n, 2))
    vel = rng.uniform(-3, 3, (n, 2))
    out = []
    for k in range(frames):
        pos = start + vel * 0.1 * k + rng.normal(0, 0.2, (n, 2))
        yaw = np.arctan2(vel[:, 1], vel[:, 0])
        keep = rng.uniform(size=n) > 0.1
        boxes = np.column_stack(
            [pos, np.full(n, 0.8), np.full(n, 4.5), np.full(n, 1.9), np.full(n, 1.6), yaw]
        )[keep]
        fp = np.column_stack([rng.uniform(-80, 80, (1, 2)), [[0.8, 4.5, 1.9, 1.6, 0.0]]])
        out.append(np.concatenate([boxes, fp]).astype(np.float32))
    return out


def timed(tracker, frames) -> tuple[list[float], list]:
    times, outs = [], []
    for k, boxes in enumerate(frames):
        t0 = time.perf_counter()
        outs.append(tracker.update(boxes, 0.1 * (k + 1)))
        times.append((time.perf_counter() - t0) * 1e3)
    return times, outs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--json", type=str)
    args = parser.parse_args()
    rows = []
    for n in COUNTS:
        frames = scene(n, args.frames, seed=n)
        t_batched, out_b = timed(BatchedTracker(), frames)
        t_ref, out_r = timed(ReferenceTracker(), frames)
        same = all(
            np.array_equal(a.ids, b.ids) and np.allclose(a.boxes, b.boxes, atol=1e-5)
            for a, b in zip(out_b, out_r, strict=True)
        )
        warm = slice(10, None)  # after births settle
        b = statistics.median(t_batched[warm])
        r = statistics.median(t_ref[warm])
        rows.append(
            {
                "objects": n,
                "batched_ms": b,
                "reference_ms": r,
                "speedup": r / b,
                "same_tracks": same,
            }
        )
        print(
            f"{n:4d} objects: batched {b:7.2f} ms  per-track {r:8.2f} ms  "
            f"speed-up {r / b:5.1f}x  identical tracks: {same}"
        )
    figures = {"rows": rows}
    write_figures(args.json, figures)


if __name__ == "__main__":
    main()
