"""The closed-loop method matrix (paper Fig. 7): success per (visibility, load, method).

One task is one scenario cell and seed: every method runs on it in turn, sharing one
:class:`~conductor.closedloop.sensing.SweepEncoder` (their runs sense the same
sweeps until the ego first acts differently). Tasks run in ``workers`` processes
(spawned, each with ``threads`` torch threads; stopping the matrix stops them, see
:mod:`conductor.core.workers`); results come back as the runs'
summaries, in task order whatever the finishing order.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from conductor.closedloop import task_cache
from conductor.closedloop.methods import CLOSED_LOOP_ENCODER_DTYPE, CLOSED_LOOP_WORLD
from conductor.closedloop.planner import DEFAULT_PLANNER, PlannerConfig
from conductor.core.errors import ConfigError
from conductor.core.workers import init_worker, process_pool


@dataclass(frozen=True)
class Task:
    scenario: str
    visibility: str
    load: int
    seed: int
    methods: tuple[str, ...]
    oracle_delay_ms: float = 0.0
    oracle_seen_only: bool = False
    planner: str = DEFAULT_PLANNER  # closedloop.planner.PLANNERS
    # the contributors' backbone: fp32, bf16 or auto (perception.model.resolve_encoder_dtype)
    encoder_dtype: str = CLOSED_LOOP_ENCODER_DTYPE
    # how the edge resamples contributor maps (perception.fusion.WARP_SAMPLINGS)
    warp_sampling: str = "bilinear"
    lattice: bool = False  # contributors on the locale's lattice (PerceptionConfig.lattice)
    box_refine: str = "on"  # contributors' boxes refine the edge's (WorldFusion.set_box_refine)
    world: str = CLOSED_LOOP_WORLD  # the simulator's world (closedloop.scenarios.build)
    # the planner's confidence cut on world-model tracks (PlannerConfig.min_track_score)
    min_track_score: float | None = PlannerConfig.min_track_score


def run_task(task: Task) -> list[dict[str, Any]]:
    """Every method of ``task`` on its scenario cell and seed: their summaries."""
    from conductor.closedloop.methods import make_source
    from conductor.closedloop.metrics import summary
    from conductor.closedloop.planner import planner_config
    from conductor.closedloop.runner import run

    planner = replace(planner_config(task.planner), min_track_score=task.min_track_score)
    from conductor.closedloop.scenarios import build
    from conductor.closedloop.sensing import shipped_encoder

    scenario = build(task.scenario, task.visibility, task.load, task.seed, task.world)
    encoder = None
    if any(m != "oracle" for m in task.methods):  # the Oracle needs no perception
        encoder = shipped_encoder(
            scenario, task.encoder_dtype, task.warp_sampling, task.lattice, task.box_refine
        )
    out = []
    for method in task.methods:
        source = make_source(
            method, scenario, task.oracle_delay_ms, task.oracle_seen_only, encoder=encoder
        )
        out.append(summary(run(scenario, source, method, planner)))
    return out


def run_matrix(
    tasks: Sequence[Task],
    workers: int = 1,
    threads: int = 1,
    on_done: Callable[[Task, list[dict[str, Any]]], None] | None = None,
    cache_dir: Path | None = None,
    on_cached: Callable[[int], None] | None = None,
) -> list[list[dict[str, Any]]]:
    """Each task's summaries, in task order (``on_done`` sees each, in task order).
    With ``cache_dir``, a task finished by an earlier run of the same code is read
    back, and each task run now is kept there as it finishes (``task_cache``);
    ``on_cached`` hears once, before any task runs, how many were read back."""
    if workers < 1 or threads < 1:
        raise ConfigError("workers and threads must be >= 1")
    cached = [task_cache.load(cache_dir, t) if cache_dir else None for t in tasks]
    if on_cached:
        on_cached(sum(c is not None for c in cached))
    results: list[list[dict[str, Any]]] = []
    if workers == 1 or all(c is not None for c in cached):
        if any(c is None for c in cached):
            init_worker(threads)
        for task, hit in zip(tasks, cached, strict=True):
            results.append(hit if hit is not None else run_and_keep(task, cache_dir))
            if on_done:
                on_done(task, results[-1])
        return results
    with process_pool(workers, threads) as pool:
        futures = [
            None if hit is not None else pool.submit(run_and_keep, t, cache_dir)
            for t, hit in zip(tasks, cached, strict=True)
        ]
        for task, hit, fut in zip(tasks, cached, futures, strict=True):
            results.append(fut.result() if fut is not None else hit or [])
            if on_done:
                on_done(task, results[-1])
        return results


def run_and_keep(task: Task, cache_dir: Path | None) -> list[dict[str, Any]]:
    """``run_task``, its summaries kept in ``cache_dir`` (when given) once it is done."""
    runs = run_task(task)
    if cache_dir is not None:
        task_cache.save(cache_dir, task, runs)
    return runs


def cell_figures(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One (cell, method)'s figures over its seeds."""
    from conductor.closedloop.metrics import SPEED_SHARE

    ttc = np.array([r["min_ttc_s"] for r in runs], float)
    aoi = [r["aoi_p95_ms"] for r in runs if r["aoi_p95_ms"] is not None]
    known = [r["threat_first_known_s"] for r in runs if r["threat_first_known_s"] is not None]
    return {
        "runs": len(runs),
        "success": float(np.mean([r["success"] for r in runs])) if runs else float("nan"),
        "collisions": int(sum(r["collision"] for r in runs)),
        "false_brake_runs": int(sum(r["false_brakes"] > 0 for r in runs)),
        # of those, runs that braked for a pedestrian or cyclist seen as a vehicle
        "distractor_brake_runs": int(sum(r.get("distractor_brakes", 0) > 0 for r in runs)),
        "slow_runs": int(sum(r["mean_speed"] < SPEED_SHARE * r["reference_speed"] for r in runs)),
        # over every run: inf (no conflict on ground truth) counts, so one near miss
        # among conflict-free runs is the cell's worst, not its median
        "min_ttc_median_s": float(np.median(ttc)) if ttc.size else float("inf"),
        "min_ttc_worst_s": float(ttc.min()) if ttc.size else float("inf"),
        "aoi_p95_median_ms": float(np.median(aoi)) if aoi else None,
        "threat_known_median_s": float(np.median(known)) if known else None,
        "seeds": [r["seed"] for r in runs],
    }
