"""The paper's evaluation (§5), one module per result; each returns data, not plots.

Every module has ``NAME``, ``cells(size, profile)`` (the policy runs it needs) and
``build(size, results, profile)`` (an :class:`ExperimentResult` from those runs);
``closed_loop`` instead has ``direct(size, profile, workers, threads, on_progress,
cache_dir)``:
its runs are closed-loop simulations, not replays of encoded scenarios.
Cells shared by several results (e.g. Joint on locale-a) run once. ``run`` does one
experiment serially; :mod:`conductor.eval.experiments.runner` runs many on a pool.
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

from conductor.core.errors import ConfigError
from conductor.eval.experiments import (
    ablation,
    aoi,
    beyond_locale,
    cliff,
    closed_loop,
    co_tenant,
    compliance,
    controller_hindsight,
    network_stress,
    prediction_sources,
    selector,
    sensitivity,
)
from conductor.eval.experiments.result import ExperimentResult
from conductor.eval.experiments.size import Size

EXPERIMENTS: dict[str, ModuleType] = {
    m.NAME: m
    for m in (
        cliff,
        compliance,
        selector,
        ablation,
        prediction_sources,
        aoi,
        sensitivity,
        beyond_locale,
        controller_hindsight,
        network_stress,
        co_tenant,
        closed_loop,
    )
}


# What ``reproduce`` runs unless told otherwise: the closed loop is opt-in
# (``--closed-loop`` or ``--only closed_loop``) while its runs cost more than the
# issue's budget (docs/status.md, issue 21).
DEFAULT_EXPERIMENTS: tuple[str, ...] = tuple(n for n in EXPERIMENTS if n != "closed_loop")


def experiment(name: str) -> ModuleType:
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise ConfigError(
            f"unknown experiment {name!r}; choose from: {', '.join(EXPERIMENTS)}"
        ) from None


def run(
    name: str, size: Size, profile: str = "paper-a10", cache_dir: Path | None = None
) -> ExperimentResult:
    """One experiment, its cells run one after the other in this process."""
    from conductor.eval.experiments.runner import run_experiments

    return run_experiments([name], size, profile, cache_dir, workers=1)[name]
