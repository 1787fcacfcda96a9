"""Does intensity give the class away? The ideal and the realistic sensor model side by
side, on seeds no sensor parameter was chosen on (issue #19).

Per model (the realistic one also with street furniture, and the whole realistic world
of ``presets.realistic_world``: Pandar64 layouts, detailed vehicles, pose error,
unsynchronised sweeps), over every agent's sweep of
the first frames of each seed: the AUC of a one-feature classifier (intensity alone)
separating vehicle returns from the rest (0.5 = no information, 1.0 = intensity
identifies the class); returns per frame; what share of line-of-sight-occluded
objects still return RSU points; and the simulation time per frame (the ratio is
what carries over between machines).

The sensor model's dev seed was 12345 (locale-b); the default report seeds 300–302
were fresh when this benchmark was written.

Usage: python benchmarks/probe_intensity.py [--preset locale-b] [--seeds 300,301,302]
       [--frames 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
from scipy.stats import rankdata

from conductor.core.provenance import write_figures
from conductor.sim.config import SensorEffectsConfig
from conductor.sim.ids import PARKED_ID_BASE
from conductor.sim.presets import PRESETS, STREET_FURNITURE, realistic_world
from conductor.sim.simulator import LocaleSimulator


def auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """Mann–Whitney AUC: P(a positive scores above a negative), ties counting half."""
    ranks = rankdata(np.concatenate([positive, negative]))
    n_pos, n_neg = len(positive), len(negative)
    return float((ranks[:n_pos].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def measure(config, seeds: list[int], frames: int) -> dict[str, float]:
    vehicle, other, points, seconds = [], [], 0, 0.0
    occluded = occluded_seen = 0
    for seed in seeds:
        sim = LocaleSimulator(config, seed)
        for _ in range(frames):
            t0 = time.perf_counter()
            frame = sim.step()
            seconds += time.perf_counter() - t0
            for scan in frame.agents:
                cloud = scan.cloud
                is_vehicle = cloud.hit_id >= PARKED_ID_BASE
                vehicle.append(cloud.intensity[is_vehicle])
                other.append(cloud.intensity[~is_vehicle])
                points += len(cloud)
            gt = frame.gt
            hidden = gt.rsu_occluded & gt.in_locale
            occluded += int(hidden.sum())
            occluded_seen += int((hidden & (gt.rsu_points > 0)).sum())
    n = len(seeds) * frames
    return {
        "auc_vehicle_vs_rest": auc(np.concatenate(vehicle), np.concatenate(other)),
        "returns_per_frame": points / n,
        "occluded_with_rsu_points": occluded_seen / max(occluded, 1),
        "seconds_per_frame": seconds / n,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="locale-b", choices=sorted(PRESETS))
    parser.add_argument("--seeds", default="300,301,302")
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--json", type=str)
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    base = PRESETS[args.preset]
    realistic = SensorEffectsConfig(model="realistic")
    variants = {
        "ideal": replace(base, sensor_effects=SensorEffectsConfig()),
        "realistic": replace(base, sensor_effects=realistic),
        "+furniture": replace(base, sensor_effects=realistic, furniture=STREET_FURNITURE),
        "realistic world": realistic_world(base),
    }
    rows = {name: measure(config, seeds, args.frames) for name, config in variants.items()}
    print(f"{args.preset}, seeds {args.seeds}, {args.frames} frames each")
    print(
        f"{'model':<10} {'AUC':>6} {'returns/frame':>14} {'occluded w/ RSU pts':>20} {'s/frame':>8}"
    )
    for model, r in rows.items():
        print(
            f"{model:<10} {r['auc_vehicle_vs_rest']:6.3f} {r['returns_per_frame']:14.0f} "
            f"{r['occluded_with_rsu_points']:20.2f} {r['seconds_per_frame']:8.3f}"
        )
    ratio = rows["realistic"]["seconds_per_frame"] / rows["ideal"]["seconds_per_frame"]
    print(f"realistic / ideal simulation time per frame: {ratio:.2f}x")
    write_figures(
        args.json,
        {"preset": args.preset, "seeds": seeds, "frames": args.frames, "rows": rows,
         "time_ratio": ratio},
    )  # fmt: skip


if __name__ == "__main__":
    main()
