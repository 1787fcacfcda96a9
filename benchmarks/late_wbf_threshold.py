"""Choose late-wbf's publish threshold on dev seeds: the score cut of maximum F1.

Runs ``eval detection``'s settings on dev runs with the WBF merge keeping every
cluster (``wbf_min_score`` 0), and reads each setting's precision–recall curve (the
1.5 m centre match, detections ranked globally): F1 at every cut, the cut where it
peaks, and F1 at the detector's own threshold (the last point of each curve). The
chosen cut becomes ``box_merge.WBF_MIN_SCORE`` (decisions/2026-12-21-late-fusion-wbf.md).
The dev runs are the perception's calibration seeds (50–51) of locale-a and locale-b,
never a seed any figure reports.

    python benchmarks/late_wbf_threshold.py [--seeds 50,51] [--seconds 2] [--json F]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from conductor.core.provenance import write_figures
from conductor.core.threads import set_compute_threads
from conductor.eval.detection_eval import EvalConfig, evaluate_detection
from conductor.perception.dataset import simulated_frames, validation_runs
from conductor.perception.model import WorldFusion, weights_for

SETTINGS = ("late", "late-wbf", "rsu+all")


def f1_cuts(curve: dict[str, list[float]]) -> tuple[np.ndarray, np.ndarray]:
    """(score at each cut, F1 there)."""
    p, r = np.asarray(curve["precision"]), np.asarray(curve["recall"])
    f1 = np.where(p + r > 0, 2 * p * r / np.maximum(p + r, 1e-12), 0.0)
    return np.asarray(curve["score"]), f1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="locale-a,locale-b")
    ap.add_argument("--seeds", default="50,51")
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--world", default="realistic")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--score-region", choices=("grid", "every-box"), default="grid",
        help="score only the boxes inside the ground truth's region (the eval's default)",
    )  # fmt: skip
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    set_compute_threads(args.threads)
    seeds = tuple(int(s) for s in args.seeds.split(","))
    runs = [
        r
        for name in args.presets.split(",")
        for r in validation_runs(name, seeds, args.seconds, args.world)
    ]
    model = WorldFusion.load(weights_for(args.world))
    _, frames = simulated_frames(runs)
    result = evaluate_detection(
        model, frames, EvalConfig(wbf_min_score=0.0, crop_detections=args.score_region == "grid")
    )
    rows = {}
    for name in SETTINGS:
        score, f1 = f1_cuts(result["pr_curves"][name]["centre"])
        best = int(np.argmax(f1))
        rows[name] = {
            "best_cut": float(score[best]),
            "f1_at_best": float(f1[best]),
            "f1_at_detector_threshold": float(f1[-1]),
            "ap@0.5": result["settings"][name]["ap@0.5"],
        }
    print(f"dev runs: {args.presets} seeds {args.seeds}, {result['frames']} frames")
    print(f"{'setting':<10} {'F1-max cut':>10} {'F1 there':>9} {'F1 at 0.2':>10} {'AP@0.5':>7}")
    for name, r in rows.items():
        print(
            f"{name:<10} {r['best_cut']:>10.3f} {r['f1_at_best']:>9.3f} "
            f"{r['f1_at_detector_threshold']:>10.3f} {r['ap@0.5']:>7.3f}"
        )
    if args.json:
        meta = {
            "presets": args.presets,
            "seeds": list(seeds),
            "seconds": args.seconds,
            "world": args.world,
            "score_region": args.score_region,
        }
        write_figures(args.json, {"meta": meta, "frames": result["frames"], **rows})


if __name__ == "__main__":
    main()
