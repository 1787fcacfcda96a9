"""Choose the box refinement's parameters on dev runs (issue #19).

Runs ``eval detection`` on dev runs with a grid of :class:`RefineConfig` variants side
by side (every variant refines the same fused boxes on the same frames) and prints,
per variant and per locale, AP@0.3/0.5/0.7 of RSU + all refined against RSU + all and
late-wbf. The dev runs are the perception's calibration seeds 50–51 of locale-a and
locale-b, and sweep junctions 60–61 (never trained on: training uses sweep 0–31, and
no figure reports them); the report sets are locale-b / locale-a 300–302 and sweep
300–301 (decisions/2026-12-25-box-refinement.md).

    python benchmarks/box_refine_dev.py [--grid weights|match|score|add|consensus|add-gate] [--more]
        [--seconds 2] [--json F]
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from conductor.core.provenance import write_figures
from conductor.core.threads import set_compute_threads
from conductor.eval.detection_eval import EvalConfig, evaluate_detection
from conductor.perception.box_refine import RefineConfig
from conductor.perception.dataset import simulated_frames, validation_runs
from conductor.perception.model import WorldFusion, weights_for

DEV = (("locale-a", (50, 51)), ("locale-b", (50, 51)), ("sweep", (60, 61)))
# the third pass: four more fresh junctions (62-65), chosen after the first report run
# showed the fresh junctions' AP@0.7 short (decisions/2026-12-25-box-refinement.md)
DEV_MORE = (("sweep", (62, 63, 64, 65)),)
FUSED_WEIGHTS = (0.0, 0.5, 1.0, 2.0, 4.0)
MIN_MEMBER_SCORES = (0.0, 0.3, 0.5)
KEYS = ("ap@0.3", "ap@0.5", "ap@0.7", "recall", "rsu_occluded_recall", "precision")
IOUS = (0.05, 0.15, 0.3)
GATES_M = (1.0, 1.5, 2.5)


def variants(grid: str) -> dict[str, RefineConfig]:
    """``weights``: the fused box's weight × the members' score floor (first pass);
    ``match``: the match's IoU × centre gate at the first pass's choice (second)."""
    if grid == "add":  # the third pass: the score rule with the added boxes' cut
        return {
            f"{score}/add{cut}": RefineConfig(score=score, add_unmatched=cut)
            for score, cut in itertools.product(("fused", "noisy-or"), (None, 0.49, 0.6, 0.75))
        }
    if grid == "add-gate":  # the fifth pass: how far from every fused box an added one lies
        return {
            f"add0.49/g{g}": RefineConfig(add_unmatched=0.49, add_gate_m=g)
            for g in (None, 2.5, 3.0, 4.0)
        } | {"addNone": RefineConfig()}
    if grid == "consensus":  # the fourth pass: added objects need ≥ n agents' boxes
        return {
            f"add{cut}/v{n}": RefineConfig(
                add_unmatched=cut, add_min_views=n if cut is not None else 1, add_gate_m=None
            )
            for cut, n in itertools.product((None, 0.3, 0.49, 0.6), (1, 2, 3))
            if cut is not None or n == 1
        }
    if grid == "score":
        return {
            f"w{w:g}/{score}": RefineConfig(fused_weight=w, score=score)
            for w, score in itertools.product((0.25, 0.5, 1.0), ("fused", "noisy-or"))
        }
    if grid == "weights":
        return {
            f"w{w:g}/m{m:g}": RefineConfig(fused_weight=w, min_member_score=m)
            for w, m in itertools.product(FUSED_WEIGHTS, MIN_MEMBER_SCORES)
        }
    return {
        f"iou{i:g}/g{g:g}": RefineConfig(iou=i, gate_m=g)
        for i, g in itertools.product(IOUS, GATES_M)
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--grid",
        choices=("weights", "match", "score", "add", "consensus", "add-gate"),
        default="weights",
    )
    ap.add_argument("--more", action="store_true", help="also the four further dev junctions")
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--world", default="realistic")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    set_compute_threads(args.threads)
    model = WorldFusion.load(weights_for(args.world))
    sets = DEV + (DEV_MORE if args.more else ())
    labels = [f"{p.removeprefix('locale-')}{s[0]}" for p, s in sets]
    table: dict[str, dict[str, dict[str, float]]] = {}
    for label, (preset, seeds) in zip(labels, sets, strict=True):
        runs = validation_runs(preset, seeds, args.seconds, args.world)
        _, frames = simulated_frames(runs)
        result = evaluate_detection(model, frames, EvalConfig(), refinements=variants(args.grid))
        table[label] = {
            name: {key: s[key] for key in KEYS} for name, s in result["settings"].items()
        }
        print(f"{preset} seeds {seeds}: {result['frames']} frames")
    grid = variants(args.grid)
    names = ["rsu+all", "late-wbf", *(f"rsu+all {v}" for v in grid)]
    names += ["rsu+selected-4", *(f"rsu+selected-4 {v}" for v in grid)]
    head = "".join(f" {label:>8}@.5 {label:>8}@.7" for label in labels)
    print(
        f"{'setting':<30}{head} {'mean@.5':>8} {'mean@.7':>8} {'recall':>7} {'occl':>7} {'prec':>7}"
    )
    for name in names:
        ap5 = [table[label][name]["ap@0.5"] for label in labels]
        ap7 = [table[label][name]["ap@0.7"] for label in labels]
        cells = "".join(f" {a:>11.3f} {b:>11.3f}" for a, b in zip(ap5, ap7, strict=True))
        n = len(labels)
        rest = [np.nanmean([table[lb][name][k] for lb in labels]) for k in KEYS[3:]]
        tail = "".join(f" {v:>7.3f}" for v in rest)
        print(f"{name:<30}{cells} {sum(ap5) / n:>8.3f} {sum(ap7) / n:>8.3f}{tail}")
    if args.json:
        meta = {
            "dev": [[p, list(s)] for p, s in sets],
            "grid": args.grid,
            "seconds": args.seconds,
            "world": args.world,
        }
        write_figures(args.json, {"meta": meta, "settings": table})


if __name__ == "__main__":
    main()
