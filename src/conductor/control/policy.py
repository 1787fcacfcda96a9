"""The seven configurations of the paper's evaluation (§5.4) as values of one config.

| policy | selector | K_cav | prediction |
| --- | --- | --- | --- |
| static-all | all CAVs | all | fresh for every track |
| random | uniform | fixed | fresh for every track |
| oracle | greedy on ground truth | fixed | fresh for every track |
| occlusion-aware | PSM evidence in RSU blind cells, greedy | fixed | fresh for every track |
| filter-only | as occlusion-aware | Algorithm 1 | fresh for every track |
| prediction-only | all CAVs | all | cache + risk-budgeted (Mechanisms 2 + 3) |
| joint | as occlusion-aware | Algorithm 1 | cache + risk-budgeted |

``filter-only`` and ``joint`` run the project's controller (union track estimate and
joint utility, ``control.controller``); ``filter-only-paper`` and ``joint-paper`` run
Algorithm 1 exactly as the paper writes it, reported beside them.

The occlusion-aware selector is eq. 2's PSM reduction restricted to the RSU's blind
cells and made set-aware (``control.selection.select_blind_greedy``). Beyond the
paper's seven: ``eq2-top-k`` (fixed K) is the paper's eq. 2 as written, the top K
CAVs by Σ ψ_j (1 − ψ_rsu); ``shadow-aware`` (fixed K) selects greedily by the RSU
shadow cells each CAV sees (geometric, from the previous update's tracks; the authors'
deployed selector is of this kind).

Every selector but ``all`` chooses among the CAVs within the pipeline's distance gate
(50 m), so random, oracle and the scored selectors compare at the same effective K.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

from conductor.core.errors import ConfigError

Selector = Literal["all", "random", "oracle", "occlusion", "eq2", "shadow"]


@dataclass(frozen=True)
class PolicyConfig:
    name: str
    selector: Selector
    adaptive_k: bool
    adaptive_prediction: bool
    fixed_k: int = 4
    controller: Literal["v2", "paper"] = "v2"  # adaptive K: the project's or Algorithm 1


POLICIES: dict[str, PolicyConfig] = {
    "static-all": PolicyConfig("static-all", "all", False, False),
    "random": PolicyConfig("random", "random", False, False),
    "oracle": PolicyConfig("oracle", "oracle", False, False),
    "occlusion-aware": PolicyConfig("occlusion-aware", "occlusion", False, False),
    "filter-only": PolicyConfig("filter-only", "occlusion", True, False),
    "prediction-only": PolicyConfig("prediction-only", "all", False, True),
    "joint": PolicyConfig("joint", "occlusion", True, True),
    "filter-only-paper": PolicyConfig("filter-only-paper", "occlusion", True, False, 4, "paper"),
    "joint-paper": PolicyConfig("joint-paper", "occlusion", True, True, 4, "paper"),
    "eq2-top-k": PolicyConfig("eq2-top-k", "eq2", False, False),
    "shadow-aware": PolicyConfig("shadow-aware", "shadow", False, False),
}


def policy(name: str, fixed_k: int | None = None) -> PolicyConfig:
    try:
        p = POLICIES[name]
    except KeyError:
        raise ConfigError(
            f"unknown policy {name!r}; choose one of: {', '.join(POLICIES)}"
        ) from None
    if fixed_k is not None:
        if fixed_k < 0:
            raise ConfigError(f"K_cav must be >= 0, got {fixed_k}")
        p = replace(p, fixed_k=fixed_k)
    return p
