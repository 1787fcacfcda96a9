"""Closed-loop matrix workers with torch's pool held to ``--threads`` alone (the old
worker set-up) and with numpy's BLAS pool held as well (``conductor.core.threads``),
side by side in one run on the same tasks.

Each arm runs the same (cell, seed) tasks in ``--workers`` spawned processes. Prints
each arm's wall clock, the CPU seconds its workers spent per task, the wall-clock
ratio, and whether both arms gave identical run summaries (they must: the thread
count of a BLAS product does not change its result here).

    python benchmarks/bench_thread_budget.py [--scenario ltap] [--visibility occluded]
        [--load 12] [--method joint] [--seeds 0,1] [--workers 2] [--json F]

Dev seeds by default (closed-loop dev set 0-9); nothing is tuned on it.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from _closedloop_cell import cell_parser, seeds_of
from conductor.closedloop.matrix import Task, run_task
from conductor.core.provenance import write_figures
from conductor.core.threads import compute_threads
from conductor.core.workers import process_pool


def torch_only(threads: int) -> None:
    """The worker set-up before the thread budget: torch's pool only."""
    import torch

    torch.set_num_threads(threads)


def timed_task(task: Task) -> tuple[list[dict[str, Any]], float, dict[str, int]]:
    """A task's summaries, the CPU seconds this worker spent on it, its thread pools."""
    before = os.times()
    out = run_task(task)
    after = os.times()
    cpu = (after.user - before.user) + (after.system - before.system)
    return out, cpu, compute_threads()


def arm(pool: ProcessPoolExecutor, tasks: list[Task]) -> dict[str, Any]:
    t0 = time.perf_counter()
    done = list(pool.map(timed_task, tasks))
    wall = time.perf_counter() - t0
    return {
        "wall_s": wall,
        "cpu_s_per_task": [round(cpu, 1) for _, cpu, _ in done],
        "worker_threads": done[0][2],
        "summaries": [s for s, _, _ in done],
    }


def main() -> None:
    parser = cell_parser(__doc__)
    parser.add_argument("--method", default="joint")
    args = parser.parse_args()
    seeds = seeds_of(args)
    tasks = [Task(args.scenario, args.visibility, args.load, s, (args.method,)) for s in seeds]
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        args.workers, ctx, initializer=torch_only, initargs=(args.threads,)
    ) as pool:
        old = arm(pool, tasks)
    with process_pool(args.workers, args.threads) as pool:
        new = arm(pool, tasks)
    rows = {
        "cell": f"{args.scenario} {args.visibility} load {args.load}, {args.method}",
        "seeds": seeds,
        "workers": args.workers,
        "threads": args.threads,
        "torch_only": {k: v for k, v in old.items() if k != "summaries"},
        "torch_and_blas": {k: v for k, v in new.items() if k != "summaries"},
        "wall_ratio": old["wall_s"] / new["wall_s"],
        "identical_summaries": old["summaries"] == new["summaries"],
    }
    for key, value in rows.items():
        print(f"{key:>20}: {value:.2f}" if isinstance(value, float) else f"{key:>20}: {value}")
    write_figures(args.json, rows)


if __name__ == "__main__":
    main()
