"""Pillar voxelization: the current ``pillarize`` against the one before the sixteenth
session (``legacy/pillars_v1.py``) and the one before the forty-third
(``legacy/pillars_v2.py``: int64 cell sort, two gathers), side by side on the same sweeps.

Prints the median time per sweep of each over the RSU and CAV sweeps of a few
locale-a frames, the ratios, and whether all give bit-identical pillars.

Usage: python benchmarks/bench_pillars.py [--frames N] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from conductor.core.provenance import write_figures
from conductor.eval.edge_setup import shipped_perception
from conductor.perception.canvas import to_locale_axes
from conductor.perception.model import points_ground_aligned
from conductor.perception.pillars import pillarize
from conductor.sim.presets import LOCALE_A
from conductor.sim.simulator import LocaleSimulator
from legacy import pillars_v1, pillars_v2  # type: ignore[import-not-found]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--json", help="also write the figures as JSON here")
    args = parser.parse_args()
    grid = shipped_perception().config.grid
    sweeps = []
    for frame in LocaleSimulator(LOCALE_A, 100).frames(args.frames / 10):
        for scan in frame.agents:
            cloud, pose = to_locale_axes(scan.cloud, scan.reported_pose)
            sweeps.append((points_ground_aligned(cloud, pose), cloud.intensity))
    versions = {"current": pillarize, "v1": pillars_v1.pillarize, "v2": pillars_v2.pillarize}
    times: dict[str, list[float]] = {name: [] for name in versions}
    same = True
    for xyz, inten in sweeps:
        for name, fn in versions.items():  # interleaved: a load change hits all alike
            t0 = time.perf_counter()
            fn(xyz, inten, grid)
            times[name].append((time.perf_counter() - t0) * 1e3)
        a = pillarize(xyz, inten, grid)
        for fn in (pillars_v1.pillarize, pillars_v2.pillarize):
            b = fn(xyz, inten, grid)
            same &= all(
                np.array_equal(getattr(a, f), getattr(b, f))
                for f in ("features", "counts", "cells")
            )
    median = {name: statistics.median(t) for name, t in times.items()}
    rows = {
        "sweeps": len(sweeps),
        "current_ms_median": median["current"],
        "v1_ms_median": median["v1"],
        "v2_ms_median": median["v2"],
        "speedup": median["v1"] / median["current"],
        "speedup_over_v2": median["v2"] / median["current"],
        "bit_identical": bool(same),
    }
    for key, value in rows.items():
        print(f"{key:>18}: {value:.2f}" if isinstance(value, float) else f"{key:>18}: {value}")
    write_figures(args.json, rows)


if __name__ == "__main__":
    main()
