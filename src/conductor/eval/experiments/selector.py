"""Fig. 4, selector quality: total and RSU-occluded recall vs K_cav on locale-b.

Random (averaged over independent draws), oracle (greedy forward selection on ground
truth), occlusion-aware (eq. 2) at each fixed K_cav, and static-all; the share of the
random→oracle RSU-occluded-recall gap the occlusion-aware selector closes at K_cav = 4.
"""

from __future__ import annotations

import numpy as np

from conductor.eval.experiments.cells import CellResult, CellSpec
from conductor.eval.experiments.result import ExperimentResult, gap_closure, recall, steady
from conductor.eval.experiments.size import Size

NAME = "selector_quality"
SELECTORS = ("random", "oracle", "occlusion-aware", "shadow-aware")


def cells(size: Size, profile: str) -> list[CellSpec]:
    scenario = size.locale_b()
    out = []
    for k in size.selector_k:
        for rep in range(size.random_repeats):
            out.append(CellSpec(scenario, "random", k, profile, repeat=rep))
        out.append(CellSpec(scenario, "oracle", k, profile))
        out.append(CellSpec(scenario, "occlusion-aware", k, profile))
        out.append(CellSpec(scenario, "shadow-aware", k, profile))
    return out + [CellSpec(scenario, "static-all", None, profile)]


def build(size: Size, results: dict[CellSpec, CellResult], profile: str) -> ExperimentResult:
    scenario = size.locale_b()
    rows = []
    by: dict[tuple[str, int], tuple[float, float]] = {}
    for k in size.selector_k:
        for sel in SELECTORS:
            reps = range(size.random_repeats) if sel == "random" else (0,)
            vals = [
                recall(
                    steady(results[CellSpec(scenario, sel, k, profile, repeat=r)].rows, size.warmup)
                )
                for r in reps
            ]
            total = float(np.nanmean([v[0] for v in vals]))
            hidden = float(np.nanmean([v[1] for v in vals]))
            ks = results[CellSpec(scenario, sel, k, profile)].rows
            k_eff = float(np.mean([r.k_cav for r in steady(ks, size.warmup)])) if ks else k
            by[(sel, k)] = (total, hidden)
            rows.append(
                {
                    "selector": sel,
                    "k_cav": k,
                    "k_cav_effective": k_eff,
                    "recall": total,
                    "rsu_occluded_recall": hidden,
                }
            )
    static_rows = steady(results[CellSpec(scenario, "static-all", None, profile)].rows, size.warmup)
    s_total, s_hidden = recall(static_rows)
    k_all = float(np.mean([r.k_cav for r in static_rows])) if static_rows else float("nan")
    rows.append(
        {
            "selector": "static-all",
            "k_cav": k_all,
            "k_cav_effective": k_all,
            "recall": s_total,
            "rsu_occluded_recall": s_hidden,
        }
    )
    summary: dict[str, float] = {"static_all_rsu_occluded_recall": s_hidden}
    k4 = size.ablation_k if size.ablation_k in size.selector_k else max(size.selector_k)
    for sel in SELECTORS:
        summary[f"{sel}_rsu_occluded_recall_k{k4}"] = by[(sel, k4)][1]
    summary[f"gap_closed_k{k4}"] = gap_closure(
        by[("occlusion-aware", k4)][1], by[("random", k4)][1], by[("oracle", k4)][1]
    )
    summary[f"shadow_gap_closed_k{k4}"] = gap_closure(
        by[("shadow-aware", k4)][1], by[("random", k4)][1], by[("oracle", k4)][1]
    )
    summary["rsu_only_rsu_occluded_recall"] = by[("occlusion-aware", min(size.selector_k))][1]
    return ExperimentResult(
        NAME,
        "Selector quality (Fig. 4): recall and RSU-occluded recall vs K_cav, locale-b",
        rows,
        summary,
        paper={
            f"random_rsu_occluded_recall_k{k4}": 0.283,
            f"oracle_rsu_occluded_recall_k{k4}": 0.365,
            f"occlusion-aware_rsu_occluded_recall_k{k4}": 0.354,
            "static_all_rsu_occluded_recall": 0.349,
            f"gap_closed_k{k4}": 0.87,
        },
        notes=[
            "Recall at a 1.5 m centre distance against in-locale objects with >= 3 returns "
            "on any cooperating agent; RSU-occluded = 3D line of sight from the RSU blocked.",
            f"Random is the mean of {size.random_repeats} independent draws.",
            "shadow-aware (not in the paper's figure): greedy coverage of the RSU's "
            "geometric shadow, the kind of selector the authors' code deploys.",
        ],
    )
