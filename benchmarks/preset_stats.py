"""Per-seed preset statistics: RSU line-of-sight occlusion and connectivity.

The issue's preset check ("locale-a occlusion within 5–15 % on every seed, locale-b
within 35–55 %"): simulates each seed for ``--seconds`` with only the RSU's LiDAR
(the occlusion test is geometric), and prints per-seed figures, their mean and
range. Tune on the dev seeds (500–519); report on the fresh ones (400–419).

Usage: python benchmarks/preset_stats.py --preset locale-b --world realistic
       --seeds 500-519 [--seconds 1] [--json FILE]
"""

from __future__ import annotations

import argparse

import numpy as np

from conductor.core.provenance import write_figures
from conductor.sim.presets import in_world, preset
from conductor.sim.simulator import LocaleSimulator
from conductor.sim.stats import RunStats

TARGETS = {"locale-a": (5.0, 15.0), "locale-b": (35.0, 55.0)}


def seed_range(text: str) -> list[int]:
    """ "500-519" or "400,401,405" -> the seeds."""
    if "-" in text:
        lo, hi = (int(v) for v in text.split("-", 1))
        return list(range(lo, hi + 1))
    return [int(v) for v in text.split(",")]


def seed_stats(name: str, world: str, seed: int, seconds: float) -> dict[str, float]:
    stats = RunStats()
    sim = LocaleSimulator(in_world(preset(name), world), seed, lidar="rsu")
    for frame in sim.frames(seconds):
        stats.add(frame, 0.0)
    return stats.summary()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=sorted(TARGETS), default="locale-b")
    parser.add_argument("--world", choices=("ideal", "realistic"), default="realistic")
    parser.add_argument("--seeds", type=seed_range, default=seed_range("500-519"))
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--json", type=str)
    args = parser.parse_args()
    lo, hi = TARGETS[args.preset]
    rows = []
    for seed in args.seeds:
        s = seed_stats(args.preset, args.world, seed, args.seconds)
        rows.append({"seed": seed, "occlusion_pct": s["rsu_occlusion_pct"], "n_mean": s["n_mean"]})
        mark = "" if lo <= s["rsu_occlusion_pct"] <= hi else "  <- outside"
        print(
            f"seed {seed}: occlusion {s['rsu_occlusion_pct']:5.1f} %   N̄ {s['n_mean']:5.1f}"
            f"   objects {s['objects_in_locale_mean']:5.1f}{mark}",
            flush=True,
        )
    occ = np.array([r["occlusion_pct"] for r in rows])
    n = np.array([r["n_mean"] for r in rows])
    inside = int(np.sum((occ >= lo) & (occ <= hi)))
    print(
        f"{args.preset} ({args.world}), {len(rows)} seeds: occlusion mean {occ.mean():.1f} %, "
        f"range {occ.min():.1f}–{occ.max():.1f} % (target {lo:.0f}–{hi:.0f} %: "
        f"{inside}/{len(rows)} seeds inside); N̄ mean {n.mean():.1f}, range "
        f"{n.min():.0f}–{n.max():.0f}"
    )
    write_figures(
        args.json,
        {
            "preset": args.preset,
            "world": args.world,
            "seconds": args.seconds,
            "per_seed": rows,
            "occlusion_mean_pct": float(occ.mean()),
            "occlusion_range_pct": [float(occ.min()), float(occ.max())],
            "seeds_inside_target": inside,
            "n_mean": float(n.mean()),
        },
    )


if __name__ == "__main__":
    main()
