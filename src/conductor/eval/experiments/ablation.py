"""Table 3, mechanism ablation on locale-a: the seven configurations side by side.

Per configuration: mean and p95 edge latency, envelope compliance (AoI ≤ 300 ms),
total recall R and RSU-occluded recall R_occ. Fixed-K configurations use K_cav = 4.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from conductor.control.policy import POLICIES
from conductor.eval.experiments.cells import CellResult, CellSpec
from conductor.eval.experiments.result import ExperimentResult, recall, steady, timing
from conductor.eval.experiments.size import Size

NAME = "mechanism_ablation"
FIXED_K = ("random", "oracle", "occlusion-aware", "eq2-top-k", "shadow-aware")


def spec_of(size: Size, policy: str, profile: str) -> CellSpec:
    k = size.ablation_k if policy in FIXED_K else None
    # Joint's cell also scores its forecasts (Table 4 reads them from the same run).
    return CellSpec(size.locale_a(), policy, k, profile, predictions=policy == "joint")


def cells(size: Size, profile: str) -> list[CellSpec]:
    return [spec_of(size, p, profile) for p in POLICIES]


def build(size: Size, results: dict[CellSpec, CellResult], profile: str) -> ExperimentResult:
    rows: list[dict[str, Any]] = []
    for p in POLICIES:
        upd = steady(results[spec_of(size, p, profile)].rows, size.warmup)
        t = timing(upd)
        r, r_occ = recall(upd)
        r_trk, r_occ_trk = recall(upd, detections=False)
        rows.append(
            {
                "policy": p,
                "k_cav_mean": float(np.mean([u.k_cav for u in upd])) if upd else float("nan"),
                "edge_mean_ms": t["edge_mean_ms"],
                "edge_p95_ms": t["edge_p95_ms"],
                "envelope": t["compliance"],
                "recall": r,
                "rsu_occluded_recall": r_occ,
                "track_recall": r_trk,
                "track_rsu_occluded_recall": r_occ_trk,
                "fresh_mean": float(np.mean([u.fresh for u in upd])) if upd else float("nan"),
                "updates": t["updates"],
            }
        )
    by = {r["policy"]: r for r in rows}
    summary: dict[str, float] = {}
    for p in ("static-all", "random", "occlusion-aware", "joint"):
        summary[f"{p}_edge_mean_ms"] = by[p]["edge_mean_ms"]
        summary[f"{p}_edge_p95_ms"] = by[p]["edge_p95_ms"]
        summary[f"{p}_envelope"] = by[p]["envelope"]
        summary[f"{p}_recall"] = by[p]["recall"]
    paper = {
        "static-all_edge_mean_ms": 233.0,
        "static-all_edge_p95_ms": 242.0,
        "static-all_envelope": 0.0,
        "static-all_recall": 0.590,
        "random_edge_mean_ms": 154.0,
        "random_edge_p95_ms": 155.0,
        "random_envelope": 0.98,
        "random_recall": 0.587,
        "occlusion-aware_edge_mean_ms": 147.0,
        "occlusion-aware_edge_p95_ms": 152.0,
        "occlusion-aware_envelope": 1.0,
        "occlusion-aware_recall": 0.592,
        "joint_edge_mean_ms": 145.0,
        "joint_edge_p95_ms": 150.0,
        "joint_envelope": 1.0,
        "joint_recall": 0.592,
    }
    return ExperimentResult(
        NAME,
        f"Mechanism ablation (Table 3): locale-a, fixed-K configurations at K_cav = "
        f"{size.ablation_k}",
        rows,
        summary,
        paper=paper,
        notes=[
            "The paper's recall ceiling (~0.6) is its detector's on Multi-V2X; this "
            "project's detector on its own simulator recalls far more, so compare "
            "recall between rows, not with the paper.",
        ],
    )
