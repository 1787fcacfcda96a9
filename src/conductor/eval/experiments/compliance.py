"""Fig. 3, cross-scale compliance: envelope compliance vs N over the density sweep.

Static-all, Prediction-only and Joint run on every sweep locale; each update is
binned by its number of cooperating agents N and the share of updates whose
composed AoI stays within 300 ms is reported per bin and policy.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from conductor.eval.experiments.cells import CellResult, CellSpec
from conductor.eval.experiments.result import N_BINS, ExperimentResult, n_bin, steady
from conductor.eval.experiments.size import Size
from conductor.network.aoi import AOI_BOUND_MS

NAME = "cross_scale_compliance"
POLICIES = ("static-all", "prediction-only", "joint", "joint-paper")


def cells(size: Size, profile: str) -> list[CellSpec]:
    return [CellSpec(s, p, None, profile) for s in size.sweep() for p in POLICIES]


def pooled_rows(size: Size, results: dict[CellSpec, CellResult], profile: str, policy: str):
    """Steady-state updates of one policy over every sweep locale."""
    out = []
    for s in size.sweep():
        out.extend(steady(results[CellSpec(s, policy, None, profile)].rows, size.warmup))
    return out


def build(size: Size, results: dict[CellSpec, CellResult], profile: str) -> ExperimentResult:
    rows: list[dict[str, Any]] = []
    summary: dict[str, float] = {}
    for p in POLICIES:
        upd = pooled_rows(size, results, profile, p)
        for lo, hi in N_BINS:
            sel = [u for u in upd if lo <= u.n_agents <= hi]
            if not sel:
                continue
            aoi = np.array([u.aoi_ms for u in sel])
            rows.append(
                {
                    "policy": p,
                    "n_bin": n_bin(lo),
                    "n_mean": float(np.mean([u.n_agents for u in sel])),
                    "updates": len(sel),
                    "compliance": float(np.mean(aoi <= AOI_BOUND_MS)),
                    "k_cav_mean": float(np.mean([u.k_cav for u in sel])),
                }
            )
        aoi_all = np.array([u.aoi_ms for u in upd])
        summary[f"{p}_compliance_all"] = float(np.mean(aoi_all <= AOI_BOUND_MS)) if upd else np.nan
        per_bin = [r["compliance"] for r in rows if r["policy"] == p]
        summary[f"{p}_compliance_min_bin"] = float(min(per_bin)) if per_bin else float("nan")
        dense = [r["compliance"] for r in rows if r["policy"] == p and r["n_bin"] == "24-33"]
        summary[f"{p}_compliance_n24"] = dense[0] if dense else float("nan")
    return ExperimentResult(
        NAME,
        "Cross-scale compliance (Fig. 3): AoI envelope compliance vs N over the density sweep",
        rows,
        summary,
        paper={
            "joint_compliance_min_bin": 1.0,
            "static-all_compliance_n24": 0.87,
            "prediction-only_compliance_n24": 0.84,
            "joint_compliance_n24": 1.0,
        },
        notes=[
            f"{size.sweep_locales} sweep locales × {size.sweep_frames} frames; N bins "
            + ", ".join(f"{lo}-{hi}" for lo, hi in N_BINS)
            + "; the paper's N = 24 figures are compared with the 24-33 bin.",
        ],
    )
