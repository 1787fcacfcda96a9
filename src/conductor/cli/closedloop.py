"""``conductor closedloop [run|sweep]``: the ego drives on the world model (issue #21).

``run``: one scenario cell with one method and seed: per-tick CSV and summary JSON
under ``--out``. ``sweep``: the Oracle delay sweep, success against the world model's
delay Δ over ``--seeds``, with the delay where success crosses 0.5. Built so far:
LTAP/OD and SCP with the Oracle, the feature-level edge (Static, Joint, Algorithm 1),
late fusion, ego-only and the CMP-class per-AV arm. ``matrix``: every method on every
(visibility, load, seed) cell, in ``--workers`` processes.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from conductor.cli.options import (
    add_box_refine,
    add_encoder_dtype,
    add_json,
    add_lattice,
    add_threads,
    add_warp_sampling,
    add_world,
    int_list,
    non_negative_int,
    positive_int,
)
from conductor.cli.output import CliError, console, figure_table, write_json
from conductor.closedloop.methods import CLOSED_LOOP_ENCODER_DTYPE, CLOSED_LOOP_WORLD, METHODS
from conductor.closedloop.planner import DEFAULT_PLANNER, PLANNERS, PlannerConfig


def _score_or_none(text: str) -> float | None:
    if text.strip().lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a score in [0, 1] or none, not {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"a score in [0, 1] or none, not {text!r}")
    return value


def _visibilities(text: str) -> list[str]:
    out = [v for v in text.split(",") if v]
    if not out or any(v not in ("occluded", "clear") for v in out):
        raise argparse.ArgumentTypeError(f"visibilities are occluded and clear, got {text!r}")
    return out


def _methods(text: str) -> list[str]:
    out = [m for m in text.split(",") if m]
    bad = [m for m in out if m not in METHODS]
    if not out or bad:
        raise argparse.ArgumentTypeError(
            f"unknown or unbuilt methods {bad or text!r}: known {', '.join(METHODS)}"
        )
    return out


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("closedloop", help="closed-loop driving on the world model")
    p.add_argument("what", nargs="?", choices=("run", "sweep", "matrix"), default="run")
    p.add_argument(
        "--scenario",
        choices=("ltap", "scp", "overtake"),
        default="ltap",
        help="LTAP/OD (left turn across the threat's path), SCP (straight crossing) or "
        "overtake (blind overtake through the oncoming lane)",
    )
    p.add_argument("--visibility", choices=("occluded", "clear"), default="clear")
    p.add_argument("--load", type=non_negative_int, default=4, help="CAVs queued (0..12)")
    p.add_argument(
        "--method",
        choices=METHODS,
        default="oracle",
        help="who makes the world model: the Oracle (ground truth, delay --delay-ms), "
        "the feature-level edge running a policy (static = every contributor, no "
        "control; joint; joint-paper = Algorithm 1), late fusion (per-agent boxes "
        "merged at the edge 50 ms after each 10 Hz sweep by rotated NMS; late-paper: "
        "every agent re-senses each 50 ms; late-wbf: weighted box fusion across agents "
        "instead of NMS), the ego alone (ego-only), or the ego fusing its "
        "neighbours on its own canvas (cmp: V2V, no RSU; cmp-range: keeping only what "
        "the authors' vehicle side keeps, ±140.8 m along and ±38.4 m across its heading)",
    )
    p.add_argument("--delay-ms", type=float, default=0.0, help="run: the Oracle's delay Δ")
    p.add_argument(
        "--oracle-seen-only",
        action="store_true",
        help="the Oracle holds only objects some agent has a line of sight to",
    )
    p.add_argument(
        "--planner",
        choices=PLANNERS,
        default=DEFAULT_PLANNER,
        help="the ego's planner: signal-aware expects vehicles facing a red light to stop "
        "while they still can at 4 m/s² (the default before 2026-12-24); authors checks "
        "every forecast as it is; "
        "authors-stale also reads each forecast's first point as the present (the "
        "world model's age goes uncompensated); anticipating adds speed planning; "
        "signal-aware-cv (the default) also checks a vehicle that can no longer stop for its "
        "red going on at its speed; signal-aware-cv-stale is the default reading each "
        "forecast's first point as the present",
    )
    p.add_argument(
        "--min-track-score",
        type=_score_or_none,
        default=PlannerConfig.min_track_score,
        help="the planner leaves out world-model tracks whose confidence (their "
        "detections' smoothed scores) is below this, in [0, 1]; none: every track",
    )
    p.add_argument("--seed", type=non_negative_int, default=0, help="run: scenario seed")
    p.add_argument(
        "--delays",
        type=int_list,
        default=list(range(0, 2501, 250)),
        help="sweep: Oracle delays, ms (N,N,... or LO-HI:STEP)",
    )
    p.add_argument("--seeds", type=int_list, default=list(range(10)), help="sweep: seeds")
    p.add_argument(
        "--visibilities",
        type=_visibilities,
        default=["clear", "occluded"],
        help="matrix: visibility cells (comma-separated)",
    )
    p.add_argument(
        "--loads", type=int_list, default=[4, 12], help="matrix: load cells, CAVs (N,N,...)"
    )
    p.add_argument(
        "--methods",
        type=_methods,
        default=["late", "static", "joint"],
        help="matrix: methods (comma-separated; oracle runs with --delay-ms)",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="matrix, sweep: processes (each with --threads compute threads)",
    )
    p.add_argument("--out", type=Path, default=Path("runs/closedloop"), help="output folder")
    p.add_argument(
        "--cache",
        type=Path,
        help="matrix, sweep: keep each finished (cell, seed) task's runs here and read back "
        "the ones an earlier run of the same code and options finished, so a stopped "
        "matrix resumes (closedloop.task_cache)",
    )
    p.add_argument("--no-animation", action="store_true", help="run: skip the animated BEV (GIF)")
    add_threads(p)
    add_encoder_dtype(p, CLOSED_LOOP_ENCODER_DTYPE)
    add_warp_sampling(p)
    add_lattice(p)
    add_box_refine(p, "edge methods: ")
    add_world(p, CLOSED_LOOP_WORLD)
    add_json(p)
    p.set_defaults(handler=closedloop)


def closedloop(args: argparse.Namespace) -> int:
    from conductor.core.threads import set_compute_threads
    from conductor.perception.model import resolve_encoder_dtype

    args.encoder_dtype = resolve_encoder_dtype(args.encoder_dtype)
    set_compute_threads(args.threads)
    if args.what == "matrix":
        return _matrix(args)
    return _sweep(args) if args.what == "sweep" else _run(args)


def _one(args: argparse.Namespace, delay_ms: float, seed: int, record: bool = False):
    from conductor.closedloop.methods import make_source
    from conductor.closedloop.planner import planner_config
    from conductor.closedloop.runner import run
    from conductor.closedloop.scenarios import build
    from conductor.closedloop.sensing import shipped_encoder

    scenario = build(args.scenario, args.visibility, args.load, seed, args.world)
    encoder = None
    if args.method != "oracle":
        encoder = shipped_encoder(
            scenario,
            args.encoder_dtype,
            args.warp_sampling,
            args.lattice == "on",
            args.box_refine,
        )
    source = make_source(args.method, scenario, delay_ms, args.oracle_seen_only, encoder=encoder)
    planner = replace(planner_config(args.planner), min_track_score=args.min_track_score)
    return run(scenario, source, args.method, planner, record=record)


def _run(args: argparse.Namespace) -> int:
    from conductor.closedloop.metrics import summary, write_ticks

    result = _one(args, args.delay_ms, args.seed, record=not args.no_animation)
    figures = {
        **summary(result),
        "delay_ms": args.delay_ms,
        "world": args.world,
        "planner": args.planner,
        "min_track_score": args.min_track_score,
    }
    if args.method != "oracle":
        figures["encoder_dtype"] = args.encoder_dtype
        figures["warp_sampling"] = args.warp_sampling
        figures["lattice"] = args.lattice
        figures["box_refine"] = args.box_refine
    stem = f"{args.scenario}-{args.visibility}-{args.load}-{args.method}-s{args.seed}"
    write_ticks(result, args.out / f"{stem}.csv")
    if not args.no_animation:
        from conductor.closedloop.animation import animate

        figures["animation"] = str(animate(result, args.out / f"{stem}.gif"))
    write_json(args.out / f"{stem}.json", figures)
    rows = [[k, _fmt(v)] for k, v in figures.items()]
    console.print(figure_table(f"closedloop {stem}", ["figure", "value"], rows))
    if args.json:
        write_json(args.json, figures)
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from conductor.closedloop.matrix import Task, run_matrix

    if args.method != "oracle":
        raise CliError("sweep is the Oracle delay sweep: --method oracle")
    tasks = [
        Task(
            args.scenario,
            args.visibility,
            args.load,
            seed,
            ("oracle",),
            float(d),
            args.oracle_seen_only,
            args.planner,
            world=args.world,
            min_track_score=args.min_track_score,
        )  # fmt: skip
        for d in args.delays
        for seed in args.seeds
    ]
    done = run_matrix(tasks, args.workers, args.threads, cache_dir=args.cache)
    runs_of = {(t.oracle_delay_ms, t.seed): r[0] for t, r in zip(tasks, done, strict=True)}
    rows, cells = [], []
    for delay in args.delays:
        runs = [runs_of[(float(delay), seed)] for seed in args.seeds]
        success = float(np.mean([r["success"] for r in runs]))
        ttc = [r["min_ttc_s"] for r in runs]
        cells.append({"delay_ms": delay, "success": success, "runs": runs})
        rows.append([f"{delay}", f"{success:.2f}", f"{np.median(ttc):.2f}"])
    crossing = inflection([c["delay_ms"] for c in cells], [c["success"] for c in cells])
    figures: dict[str, Any] = {
        "scenario": args.scenario,
        "visibility": args.visibility,
        "load": args.load,
        "seeds": args.seeds,
        "oracle_seen_only": args.oracle_seen_only,
        "planner": args.planner,
        "min_track_score": args.min_track_score,
        "world": args.world,
        "cells": cells,
        "inflection_ms": crossing,
        "paper_inflection_ms": 300.0,
    }
    title = (
        f"Oracle delay sweep, {args.scenario} {args.visibility} load {args.load}, "
        f"{len(args.seeds)} seeds: success 0.5 at "
        + ("never" if crossing is None else f"{crossing:.0f} ms")
        + " (paper: ≈ 300 ms)"
    )
    console.print(figure_table(title, ["Δ (ms)", "success", "median min-TTC (s)"], rows))
    args.out.mkdir(parents=True, exist_ok=True)
    seen = "-seen" if args.oracle_seen_only else ""
    stem = f"oracle-sweep-{args.scenario}-{args.visibility}{seen}-{args.planner}"
    write_json(args.out / f"{stem}.json", figures)
    if args.json:
        write_json(args.json, figures)
    return 0


def _failures(fig: dict[str, Any]) -> str:
    """Collision / false-brake / slow runs; false brakes on a pedestrian or cyclist that
    the world model held as a vehicle in brackets where there are any."""
    riders = fig["distractor_brake_runs"]
    false = f"{fig['false_brake_runs']}" + (f" ({riders})" if riders else "")
    return f"{fig['collisions']}/{false}/{fig['slow_runs']}"


def _matrix(args: argparse.Namespace) -> int:
    from conductor.closedloop.matrix import Task, cell_figures, run_matrix
    from conductor.closedloop.scenarios import SCENARIOS

    for load in args.loads:  # a bad cell fails before any run starts
        SCENARIOS[args.scenario]("clear", load, 0)
    tasks = [
        Task(
            args.scenario,
            vis,
            load,
            seed,
            tuple(args.methods),
            args.delay_ms,
            args.oracle_seen_only,
            args.planner,
            args.encoder_dtype,
            args.warp_sampling,
            args.lattice == "on",
            args.box_refine,
            args.world,
            args.min_track_score,
        )  # fmt: skip
        for vis in args.visibilities
        for load in args.loads
        for seed in args.seeds
    ]

    def done(task: Task, runs: list[dict[str, Any]]) -> None:
        line = ", ".join(f"{r['method']} {_outcome(r)}" for r in runs)
        console.print(f"{task.visibility} load {task.load} seed {task.seed}: {line}")

    results = run_matrix(tasks, args.workers, args.threads, on_done=done, cache_dir=args.cache)
    cells: list[dict[str, Any]] = []
    rows = []
    for vis in args.visibilities:
        for load in args.loads:
            for method in args.methods:
                runs = [
                    r
                    for task, task_runs in zip(tasks, results, strict=True)
                    if task.visibility == vis and task.load == load
                    for r in task_runs
                    if r["method"] == method
                ]
                fig = cell_figures(runs)
                cells.append(
                    {"visibility": vis, "load": load, "method": method, **fig, "summaries": runs}
                )
                aoi = fig["aoi_p95_median_ms"]
                rows.append(
                    [
                        vis,
                        str(load),
                        method,
                        f"{fig['success']:.2f}",
                        _failures(fig),
                        f"{fig['min_ttc_median_s']:.2f} ({fig['min_ttc_worst_s']:.2f})",
                        "-" if aoi is None else f"{aoi:.0f}",
                    ]
                )
    figures: dict[str, Any] = {
        "scenario": args.scenario,
        "seeds": args.seeds,
        "visibilities": args.visibilities,
        "loads": args.loads,
        "methods": args.methods,
        "planner": args.planner,
        "min_track_score": args.min_track_score,
        "encoder_dtype": args.encoder_dtype,
        "warp_sampling": args.warp_sampling,
        "lattice": args.lattice,
        "box_refine": args.box_refine,
        "world": args.world,
        "cells": cells,
    }
    title = f"closed-loop matrix, {args.scenario}, {len(args.seeds)} seeds per cell"
    header = [
        "visibility",
        "load",
        "method",
        "success",
        "coll/false-brake (on riders)/slow",
        "min-TTC med (worst), s",
        "AoI p95 med (ms)",
    ]
    console.print(figure_table(title, header, rows))
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / f"matrix-{args.scenario}.json", figures)
    if args.json:
        write_json(args.json, figures)
    return 0


def _outcome(r: dict[str, Any]) -> str:
    """ok, or why not: collision / false brake / slow (min-TTC in brackets)."""
    from conductor.closedloop.metrics import SPEED_SHARE

    if r["success"]:
        return f"ok ({r['min_ttc_s']:.1f} s)"
    why = [
        w
        for w, bad in (
            ("collision", r["collision"]),
            ("false brake", r["false_brakes"] > 0),
            ("slow", r["mean_speed"] < SPEED_SHARE * r["reference_speed"]),
        )
        if bad
    ]
    return f"FAIL {'+'.join(why)} ({r['min_ttc_s']:.1f} s)"


def inflection(delays: list[float], success: list[float]) -> float | None:
    """The first delay where success falls through 0.5 (linear between the cells)."""
    for k in range(len(delays) - 1):
        (d0, s0), (d1, s1) = (delays[k], success[k]), (delays[k + 1], success[k + 1])
        if s0 >= 0.5 > s1:
            return float(d0 + (s0 - 0.5) / (s0 - s1) * (d1 - d0))
    return None


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3f}"
    return str(value)
