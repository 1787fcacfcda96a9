"""The selective uplink, offline: uplink bytes per cycle saved, and how far the
selector's choices and the recall move (``conductor.service.selective_study``).

Both modes run the service's own edge logic (``EdgeCore``: gate, jitter buffer,
``EdgePipeline.step``) over the same encoded frames with modelled stage times, so the
comparison does not depend on this machine's load. Frames come from the scenario
cache (``data/exp-cache``), encoded once with the shipped weights.

Usage: python benchmarks/selective_uplink.py [--preset locale-a] [--seed 100]
           [--frames 100] [--policy joint] [--profile paper-a10] [--lag 2] [--hold 0 ...]
           [--json FILE]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from conductor.core.provenance import write_figures
from conductor.eval.edge_setup import build_pipeline, shipped_models
from conductor.eval.experiments.cells import Scenario, encode_scenario
from conductor.service.selective_study import compare


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--preset", action="append", choices=("locale-a", "locale-b"))
    p.add_argument("--seed", type=int, default=100, help="traffic seed (100+ held out)")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--policy", default="joint")
    p.add_argument("--profile", default="paper-a10")
    p.add_argument("--lag", type=int, default=2, help="cycles until a CAV hears its selection")
    p.add_argument(
        "--hold", type=int, action="append",
        help="cycles a CAV keeps sending features after it was last asked (several: one "
        "run each; default 0)",
    )  # fmt: skip
    p.add_argument("--cache", type=Path, default=Path("data/exp-cache"))
    p.add_argument("--json", help="also write the figures as JSON here")
    args = p.parse_args()
    results = {}
    for name in args.preset or ("locale-a", "locale-b"):
        scenario = Scenario(name, args.seed, args.frames)
        frames = encode_scenario(scenario, args.cache)
        model, predictor = shipped_models(scenario.sim_config(), args.seed)

        def make(model=model, predictor=predictor):
            return build_pipeline(
                model, predictor, args.policy, args.seed, args.profile, 130.0, "modelled"
            )

        for hold in args.hold or [0]:
            key = name if not args.hold else f"{name}/hold-{hold}"
            results[key] = r = compare(frames, make, args.lag, hold=hold)
            print(
                f"{name} s{args.seed} ({r['updates']} updates, {args.policy}, lag {args.lag}, "
                f"hold {hold}): uplink {r['full']['uplink_bytes_per_cycle'] / 1e3:.1f} -> "
                f"{r['selective']['uplink_bytes_per_cycle'] / 1e3:.1f} KB/cycle "
                f"({100 * r['bytes_saved_share']:.1f} % saved); K*_cav chosen "
                f"{r['full']['chosen_mean']:.2f} / {r['selective']['chosen_mean']:.2f}, fused "
                f"{r['full']['k_cav_mean']:.2f} / {r['selective']['k_cav_mean']:.2f}; same "
                f"choice {100 * r['same_choice_share']:.0f} % (Jaccard "
                f"{r['choice_jaccard_mean']:.2f}); chosen fused "
                f"{100 * r['chosen_fused_share']:.0f} %; RSU-occluded recall "
                f"{r['full']['rsu_occluded_recall']:.3f} / "
                f"{r['selective']['rsu_occluded_recall']:.3f}, recall "
                f"{r['full']['recall']:.3f} / {r['selective']['recall']:.3f}",
                flush=True,
            )
    if args.json:
        write_figures(args.json, {"benchmark": "selective_uplink", "seed": args.seed,
                                  "policy": args.policy, "profile": args.profile,
                                  "lag": args.lag, "results": results})  # fmt: skip
    else:
        print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
