"""Contributor selectors as strategies behind one small protocol (Mechanism 1's seam).

A selector sees one update's :class:`SelectionContext` (every accepted agent's PSM
warped onto the RSU grid, the CAVs' positions, which CAVs lie within the distance
gate, the previous update's tracks) and returns up to ``k`` CAVs as indices into the
context's CAV list, best first. The edge builds its selector from the policy's
``selector`` name through :data:`SELECTORS`; a strategy that needs what the edge does
not have (the ground-truth oracle of the evaluation) is injected into
``EdgePipeline`` instead, and lives with the evaluation (``conductor.eval.oracle``).
The selection mathematics is in :mod:`conductor.control.selection`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from conductor.control.selection import (
    occlusion_scores,
    rsu_blind_cells,
    select_blind_greedy,
    select_random,
    select_shadow_greedy,
    select_top,
)
from conductor.core.contracts import Detections
from conductor.core.errors import ConfigError


@dataclass(frozen=True)
class SelectionContext:
    """One update's inputs to a selector.

    conf (J, H, W): PSMs (max over anchors) on the RSU grid, row 0 the RSU's, rows 1..
    the CAVs'; cav_xy (J − 1, 2) CAV positions relative to the RSU, metres; ok (J − 1,)
    the CAVs inside the distance gate; blockers (B, 2) the previous update's track
    centres relative to the RSU; detect(cavs) fuses the RSU with those CAVs (indices
    into the CAV list) and detects, for strategies that score candidate sets.
    """

    conf: np.ndarray
    cav_xy: np.ndarray
    ok: np.ndarray
    blockers: np.ndarray
    half_extent: float
    rng: np.random.Generator
    detect: Callable[[Sequence[int]], Detections]

    @property
    def n_cav(self) -> int:
        return len(self.cav_xy)


class Selector(Protocol):
    """Up to ``k`` CAVs of ``ctx`` (indices into its CAV list), best first."""

    def __call__(self, ctx: SelectionContext, k: int) -> np.ndarray: ...


@dataclass(frozen=True)
class SelectorParams:
    """The thresholds of the PSM-based selectors (chosen on dev seeds; see the docs)."""

    rsu_blind_threshold: float = 0.1  # RSU ψ below this within ``blind_reach_cells``: blind
    blind_reach_cells: int = 1
    selection_confidence: float = 0.3  # CAV ψ counted by the blind-cell greedy
    cover_reach_cells: int = 1  # a pick's evidence covers this many cells around it
    eq2_confidence: float = 0.5  # ψ counted by the paper's top-K eq. 2
    # The controller's count of the objects a CAV adds: where the RSU's ψ stays below
    # this within ``blind_reach_cells`` (it sees too little to detect), set a priori
    object_rsu_threshold: float = 0.3


@dataclass(frozen=True)
class AllSelector:
    """Every CAV, gate or not (Static-all, Prediction-only)."""

    def __call__(self, ctx: SelectionContext, k: int) -> np.ndarray:
        return np.arange(ctx.n_cav)


@dataclass(frozen=True)
class RandomSelector:
    def __call__(self, ctx: SelectionContext, k: int) -> np.ndarray:
        return select_random(ctx.n_cav, ctx.ok, k, ctx.rng)


@dataclass(frozen=True)
class BlindCellSelector:
    """The occlusion-aware selector: greedy PSM evidence in the RSU's blind cells."""

    params: SelectorParams = SelectorParams()

    def __call__(self, ctx: SelectionContext, k: int) -> np.ndarray:
        p = self.params
        blind = rsu_blind_cells(ctx.conf[0], p.rsu_blind_threshold, p.blind_reach_cells)
        return select_blind_greedy(
            ctx.conf[1:], blind, ctx.ok, k, p.selection_confidence, p.cover_reach_cells
        )


@dataclass(frozen=True)
class Eq2Selector:
    """The paper's eq. 2 as written: top K by Σ ψ_j (1 − ψ_rsu)."""

    params: SelectorParams = SelectorParams()

    def __call__(self, ctx: SelectionContext, k: int) -> np.ndarray:
        scores = occlusion_scores(ctx.conf[1:], ctx.conf[0], self.params.eq2_confidence)
        return select_top(scores, ctx.ok, k)


@dataclass(frozen=True)
class ShadowSelector:
    """Geometric: the RSU shadow cells (behind last update's tracks) each CAV sees."""

    def __call__(self, ctx: SelectionContext, k: int) -> np.ndarray:
        return select_shadow_greedy(ctx.cav_xy, ctx.blockers, ctx.ok, k, ctx.half_extent)


# The edge's selectors by the policy's ``selector`` name. "oracle" is not here: it
# needs ground truth and is injected by the evaluation.
SELECTORS: dict[str, Callable[[SelectorParams], Selector]] = {
    "all": lambda _p: AllSelector(),
    "random": lambda _p: RandomSelector(),
    "occlusion": BlindCellSelector,
    "eq2": Eq2Selector,
    "shadow": lambda _p: ShadowSelector(),
}


def make_selector(name: str, params: SelectorParams | None = None) -> Selector:
    try:
        factory = SELECTORS[name]
    except KeyError:
        raise ConfigError(
            f"selector {name!r} is not built into the edge (one of {', '.join(SELECTORS)}); "
            "inject it as EdgePipeline(selector=...)"
        ) from None
    return factory(params or SelectorParams())
