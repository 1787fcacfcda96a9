"""``conductor reproduce``: every result of the paper's evaluation, as a report."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

from conductor.cli.options import (
    add_box_refine,
    add_encoder_dtype,
    add_json,
    add_lattice,
    add_world,
    positive_int,
    seed_value,
)
from conductor.cli.output import (
    ProgressLines,
    console,
    err_console,
    figure_table,
    progress,
    write_json,
)
from conductor.cli.profile import resolve_profile
from conductor.closedloop.methods import CLOSED_LOOP_ENCODER_DTYPE, CLOSED_LOOP_WORLD
from conductor.closedloop.planner import DEFAULT_PLANNER, PLANNERS
from conductor.sim.presets import WORLDS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="regenerate the paper's evaluation as a report")
    p.add_argument(
        "--quick",
        action="store_true",
        help="the quick size (realistic world: about 55 min encoding afresh, 32 min cached; "
        "ideal: about 27 min; 2 cores)",
    )
    p.add_argument(
        "--profile",
        default="paper-a10",
        help="paper-a10, paper-a10-batched, local (profiles/local.json; profiled first if "
        "missing) or a file",
    )
    p.add_argument("--out", type=Path, default=Path("report"), help="report folder")
    p.add_argument("--only", help="comma-separated experiment names (default: all but closed_loop)")
    p.add_argument(
        "--closed-loop",
        action="store_true",
        help="also run the closed loop (Figs. 7-8, Table 6, the Oracle sweep; quick: "
        "about 7 min on 2 idle cores, full: hours, docs/results.md)",
    )
    p.add_argument(
        "--seed",
        type=seed_value,
        help="traffic seed of locale-a and of the density sweep, whose geometries it also "
        "draws (default: 100; the models never trained on seeds >= 100)",
    )
    p.add_argument(
        "--selector-seed",
        type=seed_value,
        help="first locale-b traffic seed of the selector figure, a block of consecutive "
        "seeds (default: 200; no selector was developed on 200+)",
    )
    p.add_argument("--workers", type=positive_int, default=2, help="worker processes")
    p.add_argument(
        "--threads",
        type=positive_int,
        default=1,
        help="compute threads per worker (torch and BLAS)",
    )
    p.add_argument(
        "--cache",
        type=Path,
        help="keep encoded scenarios here between runs, and the closed loop's finished "
        "tasks under DIR/closed-loop (a stopped closed-loop section resumes)",
    )
    add_world(p)
    add_box_refine(p, where="open loop: ")
    add_encoder_dtype(p, CLOSED_LOOP_ENCODER_DTYPE, where="closed loop: ")
    p.add_argument(
        "--closedloop-world",
        choices=WORLDS,
        default=CLOSED_LOOP_WORLD,
        help="the closed loop's simulated world (its scenarios' cast is the same in both; "
        "default: %(default)s, the world its figures in docs/results.md were measured in)",
    )
    add_lattice(p, flag="--closedloop-lattice", where="closed loop: ")
    add_box_refine(p, flag="--closedloop-box-refine", where="closed loop, edge methods: ")
    p.add_argument(
        "--closedloop-planner",
        choices=PLANNERS,
        default=DEFAULT_PLANNER,
        help="closed loop: the ego's planner in the method matrix (the Oracle sweeps keep "
        "theirs; default: %(default)s; signal-aware-cv-stale reads each forecast's first "
        "point as the present, decisions/2026-12-25-stale-default-planner.md)",
    )
    add_json(p)
    p.set_defaults(handler=reproduce)


def reproduce(args: argparse.Namespace) -> int:
    import platform
    import sys
    import time

    import torch

    from conductor.control.cost_model import profile as load_profile
    from conductor.eval.experiments import DEFAULT_EXPERIMENTS, experiment
    from conductor.eval.experiments.report import write_report
    from conductor.eval.experiments.runner import run_experiments
    from conductor.eval.experiments.size import FULL, QUICK
    from conductor.perception.model import resolve_encoder_dtype

    names = [n.strip() for n in args.only.split(",")] if args.only else list(DEFAULT_EXPERIMENTS)
    if args.closed_loop and "closed_loop" not in names:
        names.append("closed_loop")
    for n in names:
        experiment(n)  # validate early
    profile_name = resolve_profile(args.profile, args.world)
    prof = load_profile(profile_name)
    size = QUICK if args.quick else FULL
    size = replace(
        size,
        seed=size.seed if args.seed is None else args.seed,
        selector_seed=size.selector_seed if args.selector_seed is None else args.selector_seed,
        world=args.world,
        box_refine=args.box_refine,
        closedloop_encoder_dtype=resolve_encoder_dtype(args.encoder_dtype),
        closedloop_world=args.closedloop_world,
        closedloop_lattice=args.closedloop_lattice == "on",
        closedloop_box_refine=args.closedloop_box_refine,
        closedloop_planner=args.closedloop_planner,
    )
    started = time.perf_counter()
    lines = None if err_console.is_terminal else ProgressLines()  # a log file: lines
    with progress() as bar:
        tasks: dict[str, Any] = {}

        def on_progress(phase: str, done: int, total: int) -> None:
            labels = {"encode": "simulating + encoding", "cells": "policy runs"}
            label = labels.get(phase, phase)
            if phase not in tasks:
                tasks[phase] = bar.add_task(label, total=total)
            bar.update(tasks[phase], completed=done)
            if lines is not None and (text := lines.line(label, done, total)):
                print(text, file=sys.stderr, flush=True)

        results = run_experiments(
            names,
            size,
            profile_name,
            args.cache,
            workers=args.workers,
            threads=args.threads,
            on_progress=on_progress,
        )
    minutes = (time.perf_counter() - started) / 60.0
    meta = {
        "command": "reproduce" + (" --quick" if args.quick else ""),
        "size": size.name,
        "seed": size.seed,
        "selector seed": size.selector_seed,
        "world": size.world,
        "box refinement": size.box_refine,
        "profile": prof.name,
        "profile hardware": prof.hardware,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "workers x threads (torch, BLAS)": f"{args.workers} x {args.threads}",
        **(
            {
                "closed-loop encoder": size.closedloop_encoder_dtype,
                "closed-loop world": size.closedloop_world,
                "closed-loop lattice": "on" if size.closedloop_lattice else "off",
                "closed-loop box refinement": size.closedloop_box_refine,
                "closed-loop planner": size.closedloop_planner,
            }
            if "closed_loop" in names
            else {}
        ),
        "torch": torch.__version__,
        "date": time.strftime("%Y-%m-%d"),
        "minutes": round(minutes, 1),
    }
    report = write_report(results, args.out, meta)
    for res in results.values():
        rows = []
        for key, value in res.summary.items():
            paper = res.paper.get(key, float("nan"))
            rows.append([key, f"{value:.3f}", "" if paper != paper else f"{paper:.3f}"])
        console.print(figure_table(res.title, ["figure", "this run", "paper"], rows))
    console.print(f"wrote {report} ({minutes:.1f} min)")
    if args.json:
        write_json(
            args.json,
            {
                "command": "reproduce",
                "meta": meta,
                "results": {
                    n: {"summary": r.summary, "paper": r.paper} for n, r in results.items()
                },
            },
        )
    return 0
