"""Choose the joint controller's object weight and view decay on dev seeds (issue #20).

For each dev scenario (locale × traffic seed, modelled stage times of one cost profile):
every fixed K_cav of the occlusion-aware selector (and all the CAVs inside its gate),
static-all (reported, not a candidate), the paper's
Algorithm 1 (``joint-paper``), and the project's controller at each candidate
(``object_weight``, ``view_decay``). The reference is the best fixed configuration
chosen in hindsight: the highest RSU-occluded recall (of the fused detections, as in
``reproduce``'s ``controller_hindsight``) among those with 100 % AoI compliance. The
pair chosen is the one with the smallest mean shortfall against it while Joint keeps
100 % compliance on every dev scenario.

Dev seeds (never reported as figures): 600–601 on locale-a, locale-b and sweep
junctions 0–2 (``--presets sweep-0,sweep-1,sweep-2``).

    python benchmarks/tune_controller.py --cache data/exp-cache --json runs/tune.json
    python benchmarks/tune_controller.py --presets sweep-0,sweep-1,sweep-2 \
        --weights 8 --view-decays 0,0.25,0.5 --json runs/tune-sweep.json
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from conductor.control.controller import ControllerConfig
from conductor.core.threads import set_compute_threads
from conductor.eval.experiments.cells import CellSpec, Scenario, encode_scenario, run_cell
from conductor.eval.experiments.controller_hindsight import ALL_IN_GATE, FIXED_K, best_compliant
from conductor.eval.run_locale import summarize


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="locale-a,locale-b")
    ap.add_argument("--seeds", default="600,601")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--weights", default="0,1,2,4,8")
    ap.add_argument(
        "--view-decays",
        default="0",
        help="ControllerConfig.view_decay values, each tried with every weight",
    )
    ap.add_argument(
        "--deadline-quantile",
        type=float,
        default=0.95,
        help="DeadlineConfig.quantile of every Joint cell (the network tail D_t holds back)",
    )
    ap.add_argument(
        "--deadline-margins",
        default="10",
        help="DeadlineConfig.margin_ms values (ms held back from D_t), each tried with the rest",
    )
    ap.add_argument(
        "--age-caps",
        default="4",
        help="ControllerConfig.age_caps values (0: no age pricing), each tried with the rest",
    )
    ap.add_argument(
        "--small-sample",
        default="empirical",
        choices=("prediction", "empirical"),
        help="DeadlineConfig.small_sample of every Joint cell (the tail before the window fills)",
    )
    ap.add_argument(
        "--world", default="ideal", choices=("ideal", "realistic"), help="the simulated world"
    )
    ap.add_argument("--profile", default="paper-a10")
    ap.add_argument("--deadline", type=float, default=130.0)
    ap.add_argument("--cache", type=Path, default=Path("data/exp-cache"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path)
    ap.add_argument(
        "--reuse",
        type=Path,
        help="a previous run's JSON: take its fixed-K, static-all and joint-paper cells "
        "(they do not depend on the project's controller) and rerun only Joint",
    )
    args = ap.parse_args()
    previous = json.loads(args.reuse.read_text())["scenarios"] if args.reuse else {}

    set_compute_threads(args.threads)
    args.cache.mkdir(parents=True, exist_ok=True)
    grid = [
        (float(w), float(r), float(m), int(a))
        for w in args.weights.split(",")
        for r in args.view_decays.split(",")
        for m in args.deadline_margins.split(",")
        for a in args.age_caps.split(",")
    ]
    out: dict[str, dict] = {}
    for name in args.presets.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            sc = Scenario(name, seed, int(round(args.seconds * 10)), world=args.world)
            frames = encode_scenario(sc, args.cache)

            def figures(spec: CellSpec, frames=frames) -> dict[str, float]:
                s = summarize(run_cell(spec, args.cache, frames).rows, args.deadline)
                keys = ("compliance_pct", "det_rsu_occluded_recall", "rsu_occluded_recall")
                keys += ("k_cav_mean",)
                return {k: s[k] for k in keys} | {
                    k: v for k, v in s.items() if k.startswith("m_hat")
                }

            cells: dict[str, dict[str, float]] = {}
            old = previous.get(f"{name}-s{seed}", {}).get("cells", {})
            cells.update({n: c for n, c in old.items() if not n.startswith("joint-w")})
            for k in FIXED_K if not old else ():
                cells[f"fixed-{k}"] = figures(
                    CellSpec(sc, "occlusion-aware", k, args.profile, args.deadline)
                )
            if not old:
                cells["fixed-all"] = figures(
                    CellSpec(sc, "occlusion-aware", ALL_IN_GATE, args.profile, args.deadline)
                )
                cells["static-all"] = figures(CellSpec(sc, "static-all", None, args.profile))
                cells["joint-paper"] = figures(
                    CellSpec(sc, "joint-paper", None, args.profile, args.deadline)
                )
            for w, r, m, a in grid:
                cfg = ControllerConfig(
                    deadline_ms=args.deadline,
                    object_weight=w,
                    view_decay=r,
                    age_pricing=a > 0,
                    age_caps=max(a, 1),
                )
                cfg = replace(
                    cfg,
                    deadline=replace(
                        cfg.deadline_config(),
                        margin_ms=m,
                        quantile=args.deadline_quantile,
                        small_sample=args.small_sample,
                    ),
                )
                cells[_joint(w, r, m, a)] = figures(
                    CellSpec(sc, "joint", None, args.profile, args.deadline, controller=cfg)
                )
            best = best_compliant(
                {
                    n: (c["compliance_pct"] / 100.0, c["det_rsu_occluded_recall"])
                    for n, c in cells.items()
                    if n.startswith("fixed")
                }
            )
            out[f"{name}-s{seed}"] = {"cells": cells, "best_fixed": best}
            print(f"\n{name} seed {seed} (best compliant fixed: {best})")
            print(f"{'cell':>14} {'compliance %':>12} {'occl. det':>9} {'occl. trk':>9} {'K':>6}")
            for n, c in cells.items():
                print(
                    f"{n:>14} {c['compliance_pct']:12.1f} {c['det_rsu_occluded_recall']:9.3f} "
                    f"{c['rsu_occluded_recall']:9.3f} {c['k_cav_mean']:6.2f}"
                )
    print(
        "\n(object weight, view decay, deadline margin, age caps): mean shortfall against the best "
        "compliant fixed K, worst shortfall, min compliance"
    )
    choice = {}
    for w, r, m, a in grid:
        gaps, comp = [], []
        for res in out.values():
            cell = res["cells"][_joint(w, r, m, a)]
            best = res["best_fixed"]
            ref = res["cells"][best]["det_rsu_occluded_recall"] if best else np.nan
            gaps.append(ref - cell["det_rsu_occluded_recall"])
            comp.append(cell["compliance_pct"])
        choice[w, r, m, a] = (
            float(np.nanmean(gaps)),
            float(np.nanmax(gaps)),
            float(min(comp)),
        )
        mean, worst, low = choice[w, r, m, a]
        print(
            f"  w = {w:g}, r = {r:g}, margin {m:g} ms, age caps {a}: shortfall {mean:+.3f} "
            f"(worst {worst:+.3f}), {low:.1f} %"
        )
    ok = [key for key, (_, _, c) in choice.items() if c >= 100.0] or list(choice)
    chosen = min(ok, key=lambda key: choice[key][0])
    print(
        f"chosen: object weight {chosen[0]:g}, view decay {chosen[1]:g}, margin {chosen[2]:g}, "
        f"age caps {chosen[3]}"
    )
    if args.json:
        names = ("object_weight", "view_decay", "deadline_margin_ms", "age_caps")
        doc = {"scenarios": out, "chosen": dict(zip(names, chosen, strict=True))}
        args.json.write_text(json.dumps(doc, indent=2))


def _joint(weight: float, decay: float, margin: float, caps: int) -> str:
    return f"joint-w{weight:g}-r{decay:g}-m{margin:g}-a{caps}"


if __name__ == "__main__":
    main()
