"""The closed loop (paper §5.10–5.11: Figs. 7–8, Table 6, the Oracle delay sweep).

Unlike the other results this one replays nothing: every run is a closed-loop
simulation in which the ego drives on the method's world model
(:mod:`conductor.closedloop`), so it runs its own tasks (``direct``) on the same
worker pool size. Reported on the closed loop's report seeds (``Size.closedloop_seed``
on; the planner and the scenarios were developed on seeds 0–9):

- the method matrix: success and min-TTC (median over every run, inf when ground truth
  never had a conflict, and the worst) per (geometry, visibility, load, method) with
  the median AoI p95 the planner saw (Figs. 7–8, Table 6 for the occluded-stressed
  cells; the CMP-class arm where it is among the methods);
- the Oracle delay sweep per geometry (clear cell, load 4): success against Δ and the
  delay where it falls through 0.5 (the paper reads Z = 300 ms there), for the default
  planner and for the authors' planner reading each forecast's first point as the
  present (``authors-stale``: the world model's age is then paid in position, the
  mechanism of the paper's bound; ``decisions/2026-12-21-stale-forecasts.md``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from conductor.eval.experiments.result import ExperimentResult
from conductor.eval.experiments.size import Size

NAME = "closed_loop"
ORACLE_LOAD = 4
# Fig. 7 (LTAP/OD) and Table 6 where the paper states a number: success per cell
PAPER: dict[str, float] = {
    "ltap_clear_4_late_success": 1.0,
    "ltap_clear_4_static_success": 1.0,
    "ltap_clear_4_joint_success": 1.0,
    "ltap_occluded_4_late_success": 0.40,
    "ltap_occluded_4_static_success": 1.0,
    "ltap_occluded_4_joint_success": 1.0,
    "ltap_clear_12_static_success": 0.20,
    "ltap_occluded_12_late_success": 0.40,
    "ltap_occluded_12_static_success": 0.10,
    "ltap_occluded_12_joint_success": 0.90,
    "scp_occluded_12_late_success": 0.30,
    "scp_occluded_12_static_success": 0.10,
    "scp_occluded_12_joint_success": 0.90,
    "scp_clear_12_static_success": 0.10,
    "scp_clear_12_joint_success": 0.90,
    "overtake_occluded_12_late_success": 0.40,
    "overtake_occluded_12_static_success": 0.10,
    "overtake_occluded_12_joint_success": 0.90,
    "overtake_clear_12_static_success": 0.20,
    "overtake_clear_12_joint_success": 1.0,
    # Table 6's min-TTC (s) of the occluded stressed cells
    "ltap_occluded_12_late_min_ttc_s": 1.3,
    "ltap_occluded_12_static_min_ttc_s": 1.0,
    "ltap_occluded_12_joint_min_ttc_s": 2.1,
    "scp_occluded_12_late_min_ttc_s": 1.0,
    "scp_occluded_12_static_min_ttc_s": 0.7,
    "scp_occluded_12_joint_min_ttc_s": 2.0,
    "overtake_occluded_12_late_min_ttc_s": 1.5,
    "overtake_occluded_12_static_min_ttc_s": 1.0,
    "overtake_occluded_12_joint_min_ttc_s": 2.6,
    # Table 6's CMP-class row: 21 occluded LTAP/OD and SCP runs pooled (mean min-TTC 0.5 s)
    "cmp_occluded_crossings_success": 0.48,
    "ltap_oracle_inflection_ms": 300.0,
    "scp_oracle_inflection_ms": 300.0,
    "ltap_oracle_stale_inflection_ms": 300.0,
    "scp_oracle_stale_inflection_ms": 300.0,
}
STALE_PLANNER = "authors-stale"
# (planner, delays of the size, summary key infix) of each Oracle sweep
SWEEPS = (
    ("default", "oracle_delays_ms", "oracle"),
    (STALE_PLANNER, "oracle_stale_delays_ms", "oracle_stale"),
)


def tasks(size: Size) -> tuple[list, list]:
    """(matrix tasks, Oracle-sweep tasks) of this size."""
    from conductor.closedloop.matrix import Task

    seeds = range(size.closedloop_seed, size.closedloop_seed + size.closedloop_seeds)
    matrix = [
        Task(
            geometry,
            vis,
            load,
            seed,
            size.closedloop_methods,
            encoder_dtype=size.closedloop_encoder_dtype,
            lattice=size.closedloop_lattice,
            box_refine=size.closedloop_box_refine,
            world=size.closedloop_world,
            planner=size.closedloop_planner,
        )  # fmt: skip
        for geometry in size.closedloop_geometries
        for vis, load in size.closedloop_cells
        for seed in seeds
    ]
    oracle_seeds = range(size.closedloop_seed, size.closedloop_seed + size.oracle_seeds)
    sweep = [
        Task(
            geometry,
            "clear",
            ORACLE_LOAD,
            seed,
            ("oracle",),
            float(delay),
            planner=planner,
            world=size.closedloop_world,
        )  # fmt: skip
        for planner, delays, _ in _sweeps(size)
        for geometry in size.closedloop_geometries
        for delay in delays
        for seed in oracle_seeds
    ]
    return matrix, sweep


def _sweeps(size: Size) -> list[tuple[str, tuple[int, ...], str]]:
    """(planner, delays, summary key infix) of each Oracle sweep of this size."""
    from conductor.closedloop.planner import DEFAULT_PLANNER

    return [
        (DEFAULT_PLANNER if planner == "default" else planner, getattr(size, field), infix)
        for planner, field, infix in SWEEPS
        if getattr(size, field)
    ]


def cell_runs(
    matrix: list, matrix_runs: list, cell: tuple[str, str, int], method: str
) -> list[dict[str, Any]]:
    """The runs of ``method`` in the (geometry, visibility, load) ``cell``, every seed."""
    return [
        r
        for task, task_runs in zip(matrix, matrix_runs, strict=True)
        if (task.scenario, task.visibility, task.load) == cell
        for r in task_runs
        if r["method"] == method
    ]


TABLE6 = "Table 6: the occluded stressed cell per geometry (paper beside)"
CROSSINGS = ("ltap", "scp")  # the paper pools its CMP-class row over these two


def _table6(size: Size, matrix: list, matrix_runs: list) -> list[dict[str, Any]]:
    """Per geometry, its occluded cell with the most CAVs: each method's success and
    median min-TTC with the paper's; then the CMP-class arm pooled over the crossing
    geometries, as the paper's row (21 runs there)."""
    from conductor.closedloop.matrix import cell_figures

    loads = [n for v, n in size.closedloop_cells if v == "occluded"]
    if not loads:
        return []
    load = max(loads)

    def runs_of(geometry: str, method: str) -> list[dict[str, Any]]:
        return cell_runs(matrix, matrix_runs, (geometry, "occluded", load), method)

    rows = []
    for geometry in size.closedloop_geometries:
        for method in size.closedloop_methods:
            fig = cell_figures(runs_of(geometry, method))
            key = f"{geometry}_occluded_{load}_{method}"
            rows.append(
                {
                    "geometry": geometry,
                    "load": load,
                    "method": method,
                    "success": fig["success"],
                    "paper_success": PAPER.get(f"{key}_success", np.nan),
                    "min_ttc_median_s": fig["min_ttc_median_s"],
                    "paper_min_ttc_s": PAPER.get(f"{key}_min_ttc_s", np.nan),
                    "collisions": fig["collisions"],
                    "runs": fig["runs"],
                }
            )
    crossings = [g for g in size.closedloop_geometries if g in CROSSINGS]
    if "cmp" in size.closedloop_methods and crossings:
        fig = cell_figures([r for g in crossings for r in runs_of(g, "cmp")])
        rows.append(
            {
                "geometry": "+".join(crossings),
                "load": load,
                "method": "cmp",
                "success": fig["success"],
                "paper_success": PAPER["cmp_occluded_crossings_success"],
                "min_ttc_median_s": fig["min_ttc_median_s"],
                "paper_min_ttc_s": np.nan,  # the paper gives a mean, 0.5 s
                "collisions": fig["collisions"],
                "runs": fig["runs"],
            }
        )
    return rows


def direct(
    size: Size,
    profile: str,
    workers: int = 1,
    threads: int = 1,
    on_progress: Callable[[str, int, int], None] | None = None,
    cache_dir: Path | None = None,
) -> ExperimentResult:
    """Every task of ``size`` (with ``cache_dir``: the closed loop's finished tasks kept
    there and read back, ``closedloop.task_cache``) and its figures."""
    from conductor.closedloop.matrix import run_matrix

    matrix, sweep = tasks(size)
    everything = matrix + sweep
    done = [0]

    def tick(_task, _runs) -> None:
        done[0] += 1
        if on_progress:
            on_progress("closed loop", done[0], len(everything))

    def cached(hits: int) -> None:  # a resumed section says how much it resumes from
        if on_progress and cache_dir is not None:
            on_progress("closed loop, read from the cache", hits, len(everything))

    results = run_matrix(
        everything, workers, threads, on_done=tick, cache_dir=cache_dir, on_cached=cached
    )
    return summarize(size, matrix, results[: len(matrix)], sweep, results[len(matrix) :])


def summarize(
    size: Size, matrix: list, matrix_runs: list, sweep: list, sweep_runs: list
) -> ExperimentResult:
    from conductor.cli.closedloop import inflection
    from conductor.closedloop.matrix import cell_figures
    from conductor.closedloop.planner import planner_config
    from conductor.perception.model import resolve_encoder_dtype

    rows: list[dict[str, Any]] = []
    summary: dict[str, float] = {}
    for geometry in size.closedloop_geometries:
        for vis, load in size.closedloop_cells:
            for method in size.closedloop_methods:
                fig = cell_figures(cell_runs(matrix, matrix_runs, (geometry, vis, load), method))
                key = f"{geometry}_{vis}_{load}_{method}"
                summary[f"{key}_success"] = fig["success"]
                summary[f"{key}_min_ttc_s"] = fig["min_ttc_median_s"]
                aoi = fig["aoi_p95_median_ms"]
                rows.append(
                    {
                        "kind": "matrix",
                        "geometry": geometry,
                        "visibility": vis,
                        "load": load,
                        "method": method,
                        "planner": size.closedloop_planner,
                        "success": fig["success"],
                        "collisions": fig["collisions"],
                        "false_brake_runs": fig["false_brake_runs"],
                        "distractor_brake_runs": fig["distractor_brake_runs"],
                        "slow_runs": fig["slow_runs"],
                        "min_ttc_median_s": fig["min_ttc_median_s"],
                        "min_ttc_worst_s": fig["min_ttc_worst_s"],
                        "aoi_p95_median_ms": np.nan if aoi is None else aoi,
                        "runs": fig["runs"],
                    }
                )
        for planner, delays, infix in _sweeps(size):
            success = []
            for delay in delays:
                runs = [
                    r
                    for task, task_runs in zip(sweep, sweep_runs, strict=True)
                    if (task.scenario, task.planner) == (geometry, planner)
                    and task.oracle_delay_ms == float(delay)
                    for r in task_runs
                ]
                s = float(np.mean([r["success"] for r in runs])) if runs else float("nan")
                success.append(s)
                rows.append(
                    {
                        "kind": "oracle-sweep",
                        "geometry": geometry,
                        "planner": planner,
                        "delay_ms": delay,
                        "success": s,
                    }
                )
            crossing = inflection([float(d) for d in delays], success)
            summary[f"{geometry}_{infix}_inflection_ms"] = np.nan if crossing is None else crossing
    table6 = _table6(size, matrix, matrix_runs)
    if table6 and table6[-1]["method"] == "cmp" and "+" in table6[-1]["geometry"]:
        summary["cmp_occluded_crossings_success"] = table6[-1]["success"]
    first, last = size.closedloop_seed, size.closedloop_seed + size.closedloop_seeds - 1
    matrix_planner = planner_config(size.closedloop_planner)
    planner_note = size.closedloop_planner + (
        ""
        if matrix_planner.reindex_by_age
        else " (reads each forecast's first point as the present)"
    )
    return ExperimentResult(
        NAME,
        "Closed loop (Figs. 7-8, Table 6, the Oracle delay sweep)",
        rows,
        summary,
        paper={k: v for k, v in PAPER.items() if k in summary},
        tables={TABLE6: table6} if table6 else {},
        notes=[
            f"Report seeds {first}-{last} ({size.closedloop_seeds} per cell; the planner and "
            "the scenarios were developed on seeds 0-9). Success = no collision, no false "
            "brake, mean speed >= 60 % of the ego's no-threat run. Methods: "
            + ", ".join(size.closedloop_methods)
            + "; cells (visibility, load): "
            + ", ".join(f"{v} {n}" for v, n in size.closedloop_cells)
            + f". Contributor backbone in {resolve_encoder_dtype(size.closedloop_encoder_dtype)} "
            f"(decisions/2026-12-24-bf16-encoder.md). Planner {planner_note}; it leaves out "
            f"world-model tracks whose confidence is below {matrix_planner.min_track_score} "
            "(decisions/2026-12-25-track-confidence.md).",
            f"Oracle sweep: clear cell, load {ORACLE_LOAD}, {size.oracle_seeds} seeds per "
            "delay; the inflection is where success falls through 0.5 (paper: Z = 300 ms). "
            "Twice: with the default planner, which reads each forecast at its age, and with "
            f"{STALE_PLANNER}, which reads a forecast's first point as the present "
            "(*_oracle_stale_*).",
            "Re-run on other seeds: conductor closedloop matrix --seeds A-B "
            "(and closedloop sweep for the Oracle).",
        ],
    )
