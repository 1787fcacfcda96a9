"""Closed-loop tasks with the contributors' backbone in fp32 and in bf16
(``PerceptionConfig.encoder_dtype``), side by side in one run on the same tasks.

Two parts, both on the shipped perception:

- the backbone alone on real sweeps (locale-a seed 100, the first frames' agents):
  milliseconds per agent in fp32 and bf16, and the largest change bf16 makes to a
  feature (relative to the map's largest) and to a PSM probability;
- the same (cell, seed) tasks through the closed loop in ``--workers`` processes, once
  per dtype: each arm's wall clock and CPU seconds per task, the wall-clock ratio, and
  each run's outcome in both arms: how many runs end the same (success, collision,
  false brakes) and the largest change of a run's min-TTC.

    python benchmarks/bench_encoder_dtype.py [--scenario ltap] [--visibility occluded]
        [--load 12] [--methods late,joint] [--seeds 0,1] [--workers 2] [--json F]
        [--backbone-only]

The backbone part also times the bf16 branch as it was before its copies were cut
(an NCHW canvas copied to channels-last, the output copied twice back) beside today's,
and checks the two give identical features.

Dev seeds by default (closed-loop dev set 0-9); nothing is tuned on it.
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from _closedloop_cell import cell_parser, seeds_of
from conductor.closedloop.matrix import Task, run_task
from conductor.core.provenance import write_figures
from conductor.core.workers import process_pool
from legacy import encoder_bf16_v1  # type: ignore[import-not-found]

OUTCOME = ("success", "collision", "false_brakes", "min_ttc_s")


def timed_task(task: Task) -> tuple[list[dict[str, Any]], float]:
    """A task's summaries and the CPU seconds this worker spent on it."""
    before = os.times()
    out = run_task(task)
    after = os.times()
    return out, (after.user - before.user) + (after.system - before.system)


def arm(pool: ProcessPoolExecutor, tasks: list[Task]) -> dict[str, Any]:
    t0 = time.perf_counter()
    done = list(pool.map(timed_task, tasks))
    return {
        "wall_s": time.perf_counter() - t0,
        "cpu_s_per_task": [round(cpu, 1) for _, cpu in done],
        "outcomes": [
            {"seed": t.seed, "method": r["method"], **{k: r[k] for k in OUTCOME}}
            for t, (runs, _) in zip(tasks, done, strict=True)
            for r in runs
        ],
    }


def backbone(threads: int, agents: int = 16) -> dict[str, float]:
    """ms per agent of the backbone in each dtype on real sweeps, and bf16's deviation."""
    import torch

    from conductor.core.threads import set_compute_threads
    from conductor.eval.edge_setup import shipped_perception
    from conductor.perception.canvas import to_locale_axes
    from conductor.perception.model import native_bf16
    from conductor.sim.presets import LOCALE_A
    from conductor.sim.simulator import LocaleSimulator

    set_compute_threads(threads)
    model = shipped_perception()
    pillars = []
    for frame in LocaleSimulator(LOCALE_A, 100).frames(0.3):
        for scan in frame.agents:
            if len(pillars) < agents:
                pillars.append(model.pillarize(*to_locale_axes(scan.cloud, scan.reported_pose)))
    out: dict[str, Any] = {}
    maps = {}
    with torch.inference_mode():
        for dtype in ("fp32", "bf16", "fp32"):  # fp32 twice: the first pass warms up
            model.set_encoder_dtype(dtype)
            model.encode_batch(pillars[:1])
            t0 = time.perf_counter()
            maps[dtype] = [model.encode_batch([p]) for p in pillars]
            out[f"{dtype}_ms_per_agent"] = (time.perf_counter() - t0) / len(pillars) * 1e3
        # the bf16 branch before its copies were cut, on the same sweeps, then now's again
        model.set_encoder_dtype("bf16")
        t0 = time.perf_counter()
        before = [encoder_bf16_v1.encode_batch(model, [p]) for p in pillars]
        out["bf16_two_copies_ms_per_agent"] = (time.perf_counter() - t0) / len(pillars) * 1e3
        t0 = time.perf_counter()
        again = [model.encode_batch([p]) for p in pillars]
        out["bf16_again_ms_per_agent"] = (time.perf_counter() - t0) / len(pillars) * 1e3
        out["copies_cut_identical"] = all(
            torch.equal(a, b) and torch.equal(a, c)
            for a, b, c in zip(before, again, maps["bf16"], strict=True)
        )
        feature, psm = 0.0, 0.0
        for a, b in zip(maps["fp32"], maps["bf16"], strict=True):
            feature = max(feature, float((a - b).abs().max() / a.abs().max()))
            pa, pb = (torch.sigmoid(model.heads(x)["cls"]) for x in (a, b))
            psm = max(psm, float((pa - pb).abs().max()))
    out["ratio"] = out["fp32_ms_per_agent"] / out["bf16_ms_per_agent"]
    now = (out["bf16_ms_per_agent"] + out["bf16_again_ms_per_agent"]) / 2
    out["copies_cut_ratio"] = out["bf16_two_copies_ms_per_agent"] / now
    out["max_feature_change"] = feature
    out["max_psm_change"] = psm
    out["bf16_native"] = native_bf16()
    return out


def main() -> None:
    parser = cell_parser(__doc__)
    parser.add_argument("--methods", default="late,joint", help="comma-separated")
    parser.add_argument(
        "--backbone-only", action="store_true", help="only the backbone part (seconds)"
    )
    args = parser.parse_args()
    seeds = seeds_of(args)
    methods = tuple(args.methods.split(","))
    rows: dict[str, Any] = {"backbone": backbone(args.threads)}
    if args.backbone_only:
        _print(rows)
        write_figures(args.json, rows)
        return
    arms = {}
    for dtype in ("fp32", "bf16"):
        tasks = [
            Task(args.scenario, args.visibility, args.load, s, methods, encoder_dtype=dtype)
            for s in seeds
        ]
        with process_pool(args.workers, args.threads) as pool:
            arms[dtype] = arm(pool, tasks)
    pairs = list(zip(arms["fp32"]["outcomes"], arms["bf16"]["outcomes"], strict=True))
    same = [all(a[k] == b[k] for k in OUTCOME[:3]) for a, b in pairs]
    finite = [
        abs(a["min_ttc_s"] - b["min_ttc_s"])
        for a, b in pairs
        if math.isfinite(a["min_ttc_s"]) and math.isfinite(b["min_ttc_s"])
    ]
    rows.update(
        {
            "cell": f"{args.scenario} {args.visibility} load {args.load}, {', '.join(methods)}",
            "seeds": seeds,
            "workers": args.workers,
            "threads": args.threads,
            "fp32": arms["fp32"],
            "bf16": arms["bf16"],
            "wall_ratio": arms["fp32"]["wall_s"] / arms["bf16"]["wall_s"],
            "same_outcome": f"{sum(same)}/{len(same)} runs (success, collision, false brakes)",
            "max_min_ttc_change_s": max(finite, default=0.0),
        }
    )
    _print(rows)
    write_figures(args.json, rows)


def _print(rows: dict[str, Any]) -> None:
    for key, value in rows.items():
        if isinstance(value, dict):
            print(f"{key:>14}:")
            for k, v in value.items():
                print(f"{'':>16}{k}: {v:.3f}" if isinstance(v, float) else f"{'':>16}{k}: {v}")
        else:
            print(f"{key:>14}: {value:.2f}" if isinstance(value, float) else f"{key:>14}: {value}")


if __name__ == "__main__":
    main()
