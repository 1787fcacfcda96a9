"""Fig. 5, AoI: p95 AoI vs N per policy, and the mean AoI decomposition at high density.

(a) pools the density-sweep cells of Fig. 3 by N bin. (b) decomposes the mean AoI
of locale-a (the dense locale, N ≈ 19–26) into its terms for Static-all,
Prediction-only and Joint; the terms of every update sum to its AoI.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from conductor.eval.experiments import ablation, compliance
from conductor.eval.experiments.cells import CellResult, CellSpec
from conductor.eval.experiments.result import N_BINS, ExperimentResult, n_bin, steady
from conductor.eval.experiments.size import Size

NAME = "aoi"
TERMS = ("backbone", "uplink", "skew", "edge", "serdes", "downlink", "consume", "drop")


def cells(size: Size, profile: str) -> list[CellSpec]:
    dense = [ablation.spec_of(size, p, profile) for p in compliance.POLICIES]
    return compliance.cells(size, profile) + dense


def term_values(row) -> dict[str, float]:
    return {
        "backbone": row.aoi_backbone_ms,
        "uplink": row.aoi_uplink_ms,
        "skew": row.aoi_skew_ms,
        "edge": row.edge_ms,
        "serdes": row.aoi_serdes_ms,
        "downlink": row.aoi_downlink_ms,
        "consume": row.aoi_consume_ms,
        "drop": row.aoi_drop_ms,
    }


def build(size: Size, results: dict[CellSpec, CellResult], profile: str) -> ExperimentResult:
    rows: list[dict[str, Any]] = []
    summary: dict[str, float] = {}
    for p in compliance.POLICIES:
        upd = compliance.pooled_rows(size, results, profile, p)
        for lo, hi in N_BINS:
            sel = [u for u in upd if lo <= u.n_agents <= hi]
            if sel:
                rows.append(
                    {
                        "part": "p95_vs_n",
                        "policy": p,
                        "n_bin": n_bin(lo),
                        "n_mean": float(np.mean([u.n_agents for u in sel])),
                        "aoi_p95_ms": float(np.percentile([u.aoi_ms for u in sel], 95)),
                        "edge_p95_ms": float(np.percentile([u.edge_ms for u in sel], 95)),
                        "updates": len(sel),
                    }
                )
        dense = steady(results[ablation.spec_of(size, p, profile)].rows, size.warmup)
        if dense:
            values = [term_values(u) for u in dense]
            mean_terms = {t: float(np.mean([v[t] for v in values])) for t in TERMS}
            total = float(np.mean([u.aoi_ms for u in dense]))
            rows.append(
                {
                    "part": "decomposition",
                    "policy": p,
                    "n_mean": float(np.mean([u.n_agents for u in dense])),
                    **{f"{t}_ms": v for t, v in mean_terms.items()},
                    "aoi_mean_ms": total,
                    "aoi_p95_ms": float(np.percentile([u.aoi_ms for u in dense], 95)),
                }
            )
            summary[f"{p}_dense_aoi_mean_ms"] = total
            summary[f"{p}_dense_aoi_p95_ms"] = rows[-1]["aoi_p95_ms"]
            summary[f"{p}_dense_edge_mean_ms"] = mean_terms["edge"]
        p95s = [r["aoi_p95_ms"] for r in rows if r["part"] == "p95_vs_n" and r["policy"] == p]
        summary[f"{p}_aoi_p95_max_over_n_ms"] = float(max(p95s)) if p95s else float("nan")
    return ExperimentResult(
        NAME,
        "AoI (Fig. 5): p95 AoI vs N per policy; mean AoI decomposition on dense locale-a",
        rows,
        summary,
        paper={
            "static-all_dense_aoi_p95_ms": 311.0,
            "joint_dense_aoi_p95_ms": 234.0,
            "joint_aoi_p95_max_over_n_ms": 234.0,
        },
        notes=[
            "Paper (N = 24): Static edge p95 233 ms → 311 ms AoI p95; Joint AoI p95 180 ms "
            "(N = 4) to 234 ms (N = 24). Here the dense point is locale-a.",
            "serdes = serialize + deserialize; drop = 50 ms per missed multicast publish.",
        ],
    )
