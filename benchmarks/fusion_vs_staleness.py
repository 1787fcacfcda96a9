"""Why does static-all recall fewer RSU-occluded objects than occlusion-aware K_cav = 4
in a run, when on the same frame fusing every CAV recalls more? (issue #19)

Replays one scenario (default: locale-a, seed 100, 10 s, modelled stage times, the
demo's profile) through static-all and occlusion-aware K_cav = 4, each with the
network model as it is and with an instant, lossless uplink (every message at the
edge the moment it is encoded). Prints, per run: the RSU-occluded recall of the
detections and of the tracks, and how many fused messages were sensed before the
update's own frame (late arrivals the jitter buffer released a cycle or more later).

    python benchmarks/fusion_vs_staleness.py --cache data/exp-cache
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from conductor.core.threads import set_compute_threads
from conductor.edge.engine import EngineConfig, ReplayEngine
from conductor.eval.edge_setup import build_pipeline, shipped_models
from conductor.eval.experiments.cells import Scenario, encode_scenario
from conductor.eval.run_locale import update_row
from conductor.network.aoi import AoIModel


@dataclass(frozen=True)
class InstantUplink:
    """Every message delivered at once, never lost (the uplink's seam for this study)."""

    def send(self, n_active: int, payload_bytes: float, rng: np.random.Generator) -> float:
        return 0.0


def replay(frames, config, seed, policy, fixed_k, transport):
    model, predictor = shipped_models(config, seed)
    pipe = build_pipeline(model, predictor, policy, seed, "paper-a10", 130.0, "modelled", fixed_k)
    engine = ReplayEngine(pipe, np.random.default_rng(seed + 1), transport, EngineConfig())
    half = model.config.grid.half_extent
    occ = det = trk = late = fused = 0.0
    for update in engine.run(frames):
        row = update_row(update, half)
        n = row.gt_occluded
        occ += n
        det += np.nan_to_num(row.det_occluded_recall) * n
        trk += np.nan_to_num(row.occluded_recall) * n
        t_frame = update.frame.t
        late += sum(1 for trip in update.fused if trip.message.t_sense < t_frame - 1e-6)
        fused += len(update.fused)
    return {
        "det_rsu_occluded_recall": det / max(occ, 1),
        "track_rsu_occluded_recall": trk / max(occ, 1),
        "late_fused_share": late / max(fused, 1),
        "fused_per_update": fused,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="locale-a")
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--cache", type=Path, default=Path("data/exp-cache"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    set_compute_threads(args.threads)
    args.cache.mkdir(parents=True, exist_ok=True)
    sc = Scenario(args.preset, args.seed, int(round(args.seconds * 10)))
    frames = encode_scenario(sc, args.cache)
    networks = {"network model": AoIModel(), "instant uplink": AoIModel(uplink=InstantUplink())}
    out = {}
    print(f"{args.preset} seed {args.seed}, {args.seconds:g} s, modelled paper-a10 stage times")
    print(f"{'policy':>18} {'network':>15} {'det occl':>9} {'track occl':>10} {'late fused':>10}")
    for policy, k in (("static-all", None), ("occlusion-aware", 4)):
        for net, transport in networks.items():
            r = replay(frames, sc.sim_config(), sc.seed, policy, k, transport)
            r["fused_per_update"] /= len(frames)
            out[f"{policy} | {net}"] = r
            print(
                f"{policy:>18} {net:>15} {r['det_rsu_occluded_recall']:9.3f} "
                f"{r['track_rsu_occluded_recall']:10.3f} {100 * r['late_fused_share']:9.1f}%"
            )
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
