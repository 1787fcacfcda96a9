"""How far an honest uplinked box lies from PSM evidence that supports it.

For each agent of a few frames of each locale, encodes the sweep with the shipped
perception (its own boxes uplinked), decodes the message with no support check and
measures, for every box, the distance from its centre to the nearest PSM cell (max over
anchors) whose quantized value is at least the box's quantized score less one quantum
(what ``perception.codec.supported_boxes`` asks within ``BOX_SUPPORT_M``). Dev seeds
only (50; the report seeds are 100+). decisions/2026-12-25-box-support.md records the
figures.

    python benchmarks/box_support_dev.py [--seed 50] [--frames 3] [--json F]
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from conductor.core.provenance import write_figures
from conductor.core.threads import set_compute_threads
from conductor.eval.edge_setup import shipped_models
from conductor.perception import codec
from conductor.perception.model import BOX_SUPPORT_M
from conductor.sim.presets import in_world, preset, sweep_locale
from conductor.sim.simulator import LocaleSimulator

LOCALES = ("locale-a", "locale-b", "sweep-60")


def support_distances(decoded: codec.Decoded, side: int, cell_m: float) -> np.ndarray:
    """(m,) metres from each box to its nearest supporting PSM cell (inf: none)."""
    best = decoded.psm_q.max(axis=0).astype(int)
    centre = -side * cell_m / 2 + (np.arange(side) + 0.5) * cell_m
    out = np.full(len(decoded.boxes), np.inf)
    for i, b in enumerate(decoded.boxes):
        rows, cols = np.nonzero(best >= round(float(b[7]) * 255) - 1)
        if len(rows):
            out[i] = float(np.min(np.hypot(centre[cols] - b[0], centre[rows] - b[1])))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=50)
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    set_compute_threads(args.threads)
    rows, every = {}, []
    for world in ("realistic", "ideal"):
        for name in LOCALES:
            cfg = in_world(sweep_locale(60) if name == "sweep-60" else preset(name), world)
            model = shipped_models(cfg, args.seed)[0].with_options(box_refine="on")
            limits = replace(model.config.codec_limits, box_support_m=None)
            sim = LocaleSimulator(cfg, args.seed)
            side, cell = limits.side, model.config.grid.out_cell
            d: list[float] = []
            with torch.inference_mode():
                for _ in range(args.frames):
                    for scan in sim.step().agents:
                        message, _ = model.message_of(scan)
                        d += support_distances(
                            codec.decode(message.payload, limits), side, cell
                        ).tolist()
            dist = np.array(d)
            every += d
            rows[f"{world}/{name}"] = {
                "boxes": len(dist),
                "max_m": float(dist.max()) if len(dist) else float("nan"),
                "p99_m": float(np.quantile(dist, 0.99)) if len(dist) else float("nan"),
                "beyond_reach": int((dist > BOX_SUPPORT_M).sum()),
            }
            r = rows[f"{world}/{name}"]
            print(
                f"{world:>9} {name:<9} boxes {r['boxes']:5d}  max {r['max_m']:.2f} m  "
                f"p99 {r['p99_m']:.2f} m  beyond {BOX_SUPPORT_M} m: {r['beyond_reach']}"
            )
    dist = np.array(every)
    total = {"boxes": len(dist), "max_m": float(dist.max()), "reach_m": BOX_SUPPORT_M,
             "beyond_reach": int((dist > BOX_SUPPORT_M).sum())}  # fmt: skip
    print(
        f"all: {total['boxes']} boxes, farthest {total['max_m']:.2f} m, "
        f"{total['beyond_reach']} beyond the {BOX_SUPPORT_M} m reach"
    )
    write_figures(
        args.json, {"seed": args.seed, "frames": args.frames, "locales": rows, "all": total}
    )


if __name__ == "__main__":
    main()
