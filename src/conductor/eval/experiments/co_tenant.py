"""A co-tenant on the edge node (issue #20): every stage 1.5x slower from one update on.

Joint on locale-a (``Size.controller_frames``), modelled stage times with a
:class:`~conductor.edge.timer.Slowdown` from update ``Size.slowdown_at``; the
per-stage refit should absorb it within a few updates. Reported: compliance over the
run, and the updates after the slowdown until the stage model's relative error
(planned vs measured stage time at each update's own load) is back under 10 %;
joint-paper (the authors' fusion-only refit) beside it.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from conductor.edge.timer import Slowdown
from conductor.eval.experiments.cells import CellResult, CellSpec
from conductor.eval.experiments.result import ExperimentResult, timing
from conductor.eval.experiments.size import Size

NAME = "co_tenant"
POLICIES = ("joint", "joint-paper")
FACTOR = 1.5


def _spec(size: Size, profile: str, policy: str) -> CellSpec:
    sc = replace(size.locale_a(), frames=size.controller_frames)
    return CellSpec(sc, policy, None, profile, slowdown=Slowdown(size.slowdown_at, FACTOR))


def cells(size: Size, profile: str) -> list[CellSpec]:
    return [_spec(size, profile, p) for p in POLICIES]


def recovery(errors: np.ndarray, start: int, tolerance: float = 0.1) -> float:
    """Updates from ``start`` until the error stays under ``tolerance`` (NaN: never)."""
    after = errors[start:]
    bad = np.nonzero(~(after < tolerance))[0]
    if len(bad) == 0:
        return 0.0
    last = int(bad[-1]) + 1
    return float(last) if last < len(after) else float("nan")


def build(size: Size, results: dict[CellSpec, CellResult], profile: str) -> ExperimentResult:
    rows: list[dict[str, Any]] = []
    summary: dict[str, float] = {}
    for p in POLICIES:
        upd = results[_spec(size, profile, p)].rows
        err = np.array([u.cost_error for u in upd], float)
        for i, u in enumerate(upd):
            rows.append(
                {
                    "policy": p,
                    "update": i,
                    "cost_error": float(err[i]),
                    "k_cav": u.k_cav,
                    "edge_ms": u.edge_ms,
                    "aoi_ms": u.aoi_ms,
                }
            )
        t = timing(upd[size.warmup :])
        summary[f"{p}_compliance"] = t["compliance"]
        summary[f"{p}_updates_to_recover"] = recovery(err, size.slowdown_at)
        before = err[size.warmup : size.slowdown_at]
        summary[f"{p}_cost_error_before"] = float(np.nanmedian(before)) if before.size else np.nan
    return ExperimentResult(
        NAME,
        f"Co-tenant slowdown (issue #20): every stage {FACTOR}x slower from update "
        f"{size.slowdown_at}",
        rows,
        summary,
        notes=[
            f"Locale-a, {size.controller_frames} frames, seed {size.seed}, profile {profile}, "
            "modelled stage times scaled from the slowdown on. Recovery: updates after the "
            "slowdown until the stage model's relative error stays under 10 %.",
        ],
    )
