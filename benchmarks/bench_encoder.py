"""One agent's encoder pass (pillars → pillar net → backbone → heads → boxes), step by
step, with the pillar net and the head decoding of before the twenty-fifth session
(``legacy/encoder_v1.py``) timed side by side on the same sweeps.

The encoder is most of a closed-loop run's time (every agent, every 10 Hz sweep).
Prints the median ms per sweep of each step, the old and new totals and their ratio,
and whether the two give identical pillar features and boxes.

Usage: python benchmarks/bench_encoder.py [--frames N] [--threads T] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from conductor.core.provenance import write_figures
from conductor.core.threads import set_compute_threads
from conductor.eval.edge_setup import shipped_perception
from conductor.perception.canvas import to_locale_axes
from conductor.perception.networks import scatter
from conductor.sim.presets import LOCALE_A
from conductor.sim.simulator import LocaleSimulator
from legacy import encoder_v1  # type: ignore[import-not-found]


def _timed(out: list[float], fn: Callable, *args):
    t0 = time.perf_counter()
    result = fn(*args)
    out.append((time.perf_counter() - t0) * 1e3)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", help="also write the figures as JSON here")
    args = parser.parse_args()
    set_compute_threads(args.threads)
    model = shipped_perception()
    grid = model.config.grid
    steps: dict[str, list[float]] = {
        k: [] for k in ("pillarize", "pfn_v1", "pfn", "backbone", "heads", "decode_v1", "decode")
    }
    same = True
    with torch.inference_mode():
        for frame in LocaleSimulator(LOCALE_A, 100).frames(args.frames / 10):
            for scan in frame.agents:
                cloud, pose = to_locale_axes(scan.cloud, scan.reported_pose)
                pillars = _timed(steps["pillarize"], model.pillarize, cloud, pose)
                f, c = torch.from_numpy(pillars.features), torch.from_numpy(pillars.counts)
                old = _timed(steps["pfn_v1"], encoder_v1.pfn_forward, model.pfn, f, c)
                new = _timed(steps["pfn"], model.pfn, f, c)
                same &= bool(torch.equal(old, new))
                canvas = scatter(new, torch.from_numpy(pillars.cells), grid.size)[None]
                feats = _timed(steps["backbone"], model.backbone, canvas)
                heads = _timed(steps["heads"], model.heads, feats)
                boxes, kind = _timed(steps["decode_v1"], encoder_v1.decode_boxes, model, heads)
                det = _timed(steps["decode"], model.decode_heads, heads, np.eye(4), 0.0)
                same &= bool(np.array_equal(det.labels, kind))
                same &= bool(np.allclose(det.boxes, boxes, atol=1e-4))
    med = {k: statistics.median(v) for k, v in steps.items()}
    shared = med["pillarize"] + med["backbone"] + med["heads"]
    rows: dict[str, float | int | bool] = {"sweeps": len(steps["pfn"]), "threads": args.threads}
    rows.update({f"{k}_ms": v for k, v in med.items()})
    rows["total_v1_ms"] = shared + med["pfn_v1"] + med["decode_v1"]
    rows["total_ms"] = shared + med["pfn"] + med["decode"]
    rows["pfn_speedup"] = med["pfn_v1"] / med["pfn"]
    rows["decode_speedup"] = med["decode_v1"] / med["decode"]
    rows["encoder_speedup"] = rows["total_v1_ms"] / rows["total_ms"]
    rows["identical"] = same
    for key, value in rows.items():
        print(f"{key:>16}: {value:.2f}" if isinstance(value, float) else f"{key:>16}: {value}")
    write_figures(args.json, rows)


if __name__ == "__main__":
    main()
