"""Run several experiments: encode their scenarios, then their cells, on a process pool.

Phase 1 simulates and encodes every distinct scenario once (cached on disk under
``cache_dir``); phase 2 replays every distinct cell (an oracle cell first: they are
the slowest). With ``workers`` = 1 everything runs in this process. Each worker
uses ``threads`` torch threads, so workers × threads should not exceed the cores.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from concurrent.futures import as_completed
from pathlib import Path

from conductor.core.workers import init_worker, process_pool
from conductor.eval.experiments.cells import CellResult, CellSpec, encode_scenario, run_cell
from conductor.eval.experiments.result import ExperimentResult
from conductor.eval.experiments.size import Size

Progress = Callable[[str, int, int], None]  # (phase, done, total)

_COST = {"oracle": 0, "static-all": 1, "prediction-only": 1}


def _encode(scenario, cache_dir: Path) -> str:
    encode_scenario(scenario, cache_dir)
    return scenario.key


def _run(spec: CellSpec, cache_dir: Path) -> CellResult:
    return run_cell(spec, cache_dir)


def run_experiments(
    names: list[str],
    size: Size,
    profile: str = "paper-a10",
    cache_dir: Path | None = None,
    workers: int = 1,
    threads: int = 1,
    on_progress: Progress | None = None,
) -> dict[str, ExperimentResult]:
    from conductor.eval.experiments import experiment

    modules = [experiment(n) for n in names]
    # a module with ``direct`` runs its own tasks (the closed loop's simulations)
    pooled = [m for m in modules if not hasattr(m, "direct")]
    specs: list[CellSpec] = []
    for m in pooled:
        for spec in m.cells(size, profile):
            if spec not in specs:
                specs.append(spec)
    specs.sort(key=lambda s: _COST.get(s.policy, 2))
    scenarios = list(dict.fromkeys(s.scenario for s in specs))
    with tempfile.TemporaryDirectory(prefix="conductor-cells-") as tmp:
        cache = cache_dir or Path(tmp)
        results = _execute(scenarios, specs, cache, workers, threads, on_progress)
    built = {m.NAME: m.build(size, results, profile) for m in pooled}
    for m in modules:
        if hasattr(m, "direct"):
            kept = cache_dir / "closed-loop" if cache_dir is not None else None
            built[m.NAME] = m.direct(size, profile, workers, threads, on_progress, kept)
    return {m.NAME: built[m.NAME] for m in modules}


def _execute(scenarios, specs, cache: Path, workers: int, threads: int, on_progress):
    def tick(phase: str, done: int, total: int) -> None:
        if on_progress:
            on_progress(phase, done, total)

    results: dict[CellSpec, CellResult] = {}
    if workers <= 1:
        init_worker(threads)
        for i, scenario in enumerate(scenarios):
            encode_scenario(scenario, cache)
            tick("encode", i + 1, len(scenarios))
        for i, spec in enumerate(specs):
            results[spec] = run_cell(spec, cache)
            tick("cells", i + 1, len(specs))
        return results
    with process_pool(workers, threads) as pool:
        jobs = [pool.submit(_encode, s, cache) for s in scenarios]
        for i, job in enumerate(as_completed(jobs)):
            job.result()
            tick("encode", i + 1, len(scenarios))
        futures = {pool.submit(_run, spec, cache): spec for spec in specs}
        for i, done in enumerate(as_completed(futures)):
            results[futures[done]] = done.result()
            tick("cells", i + 1, len(specs))
    return results
