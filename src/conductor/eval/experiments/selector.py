"""Fig. 4, selector quality: total and RSU-occluded recall vs K_cav on locale-b.

Random (averaged over independent draws), oracle (greedy forward selection on ground
truth), occlusion-aware (the edge's selector: PSM evidence in RSU blind cells, greedy),
eq. 2 top-K as the paper writes it, shadow-aware, each at fixed K_cav, and static-all;
the share of the random→oracle RSU-occluded-recall gap each scored selector closes at
K_cav = 4, on the line-of-sight flag (the paper's) and on the point-count flag
(RSU-hidden: no RSU return), whose gap is wider because the RSU alone finds almost
none of those objects.

Recalls are pooled over ``size.selector_seeds`` traffic seeds of locale-b: one seed
is one set of parked and moving vehicles, so its frames are strongly correlated and a
single seed's gap closure says little. Many seeds of a few frames each therefore
measure more than a few long ones (``decisions/2026-12-12-selector-sampling.md``); the
per-seed range and a seed-bootstrap interval are reported beside the pooled closure.
"""

from __future__ import annotations

import numpy as np

from conductor.eval.experiments.cells import CellResult, CellSpec, Scenario
from conductor.eval.experiments.result import (
    ExperimentResult,
    gap_closure,
    hidden_recall,
    recall,
    seed_bootstrap_gap_closure,
    steady,
)
from conductor.eval.experiments.size import Size

NAME = "selector_quality"
SELECTORS = ("random", "oracle", "occlusion-aware", "eq2-top-k", "shadow-aware")
BOOTSTRAP_SEED = 0  # the seed resampling behind the 90 % intervals: fixed, so reports repeat
SCORED = {
    "gap_closed": "occlusion-aware",
    "eq2_gap_closed": "eq2-top-k",
    "shadow_gap_closed": "shadow-aware",
}


def cells(size: Size, profile: str) -> list[CellSpec]:
    out = []
    for scenario in size.locale_b():
        for k in size.selector_k:
            for rep in range(size.random_repeats):
                out.append(CellSpec(scenario, "random", k, profile, repeat=rep))
            out += [CellSpec(scenario, sel, k, profile) for sel in SELECTORS if sel != "random"]
        out.append(CellSpec(scenario, "static-all", None, profile))
    return out


def _pooled(
    size: Size,
    results: dict[CellSpec, CellResult],
    scenarios: list[Scenario],
    sel: str,
    k: int | None,
    profile: str,
) -> tuple[float, float, float, float]:
    """Recall, RSU-occluded and RSU-hidden recall (each the mean over random draws) and
    mean K_cav."""
    reps = range(size.random_repeats) if sel == "random" else (0,)
    per_rep = [
        [
            row
            for sc in scenarios
            for row in steady(results[CellSpec(sc, sel, k, profile, repeat=r)].rows, size.warmup)
        ]
        for r in reps
    ]
    vals = [(*recall(rows), hidden_recall(rows)) for rows in per_rep]
    k_eff = float(np.mean([r.k_cav for r in per_rep[0]])) if per_rep[0] else float("nan")
    return (
        float(np.nanmean([v[0] for v in vals])),
        float(np.nanmean([v[1] for v in vals])),
        float(np.nanmean([v[2] for v in vals])),
        k_eff,
    )


def build(size: Size, results: dict[CellSpec, CellResult], profile: str) -> ExperimentResult:
    scenarios = size.locale_b()
    rows = []
    by: dict[tuple[str, int], tuple[float, float, float]] = {}
    for k in size.selector_k:
        for sel in SELECTORS:
            total, occluded, hidden, k_eff = _pooled(size, results, scenarios, sel, k, profile)
            by[(sel, k)] = (total, occluded, hidden)
            rows.append(
                {
                    "selector": sel,
                    "k_cav": k,
                    "k_cav_effective": k_eff if np.isfinite(k_eff) else float(k),
                    "recall": total,
                    "rsu_occluded_recall": occluded,
                    "rsu_hidden_recall": hidden,
                }
            )
    s_total, s_occ, s_hidden, k_all = _pooled(size, results, scenarios, "static-all", None, profile)
    rows.append(
        {
            "selector": "static-all",
            "k_cav": k_all,
            "k_cav_effective": k_all,
            "recall": s_total,
            "rsu_occluded_recall": s_occ,
            "rsu_hidden_recall": s_hidden,
        }
    )
    summary: dict[str, float] = {
        "static_all_rsu_occluded_recall": s_occ,
        "static_all_rsu_hidden_recall": s_hidden,
        "locale_b_seeds": float(len(scenarios)),
    }
    k4 = size.ablation_k if size.ablation_k in size.selector_k else max(size.selector_k)
    for sel in SELECTORS:
        summary[f"{sel}_rsu_occluded_recall_k{k4}"] = by[(sel, k4)][1]
        summary[f"{sel}_rsu_hidden_recall_k{k4}"] = by[(sel, k4)][2]
    per_seed = {  # RSU-occluded recall at K_cav = k4 of each selector on each seed
        (sel, sc): _pooled(size, results, [sc], sel, k4, profile)[1]
        for sel in SELECTORS
        for sc in scenarios
    }
    occluded_per_seed = np.array(  # the weights of the pooled RSU-occluded recall
        [
            sum(
                r.gt_occluded
                for r in steady(results[CellSpec(sc, "oracle", k4, profile)].rows, size.warmup)
            )
            for sc in scenarios
        ],
        float,
    )
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    for key, sel in SCORED.items():
        summary[f"{key}_k{k4}"] = gap_closure(
            by[(sel, k4)][1], by[("random", k4)][1], by[("oracle", k4)][1]
        )
        summary[f"{key}_hidden_k{k4}"] = gap_closure(
            by[(sel, k4)][2], by[("random", k4)][2], by[("oracle", k4)][2]
        )
        gaps = [
            gap_closure(per_seed[(sel, sc)], per_seed[("random", sc)], per_seed[("oracle", sc)])
            for sc in scenarios
        ]
        sel_r, rnd_r, orc_r = (
            np.array([per_seed[(s, sc)] for sc in scenarios]) for s in (sel, "random", "oracle")
        )
        lo, hi = seed_bootstrap_gap_closure(
            sel_r,
            rnd_r,
            orc_r,
            occluded_per_seed,
            rng,
        )
        summary[f"{key}_k{k4}_ci_lo"], summary[f"{key}_k{k4}_ci_hi"] = lo, hi
        finite = [g for g in gaps if np.isfinite(g)]
        summary[f"{key}_k{k4}_seed_min"] = float(min(finite)) if finite else float("nan")
        summary[f"{key}_k{k4}_seed_max"] = float(max(finite)) if finite else float("nan")
    k0 = min(size.selector_k)
    summary["rsu_only_rsu_occluded_recall"] = by[("occlusion-aware", k0)][1]
    summary["rsu_only_rsu_hidden_recall"] = by[("occlusion-aware", k0)][2]
    return ExperimentResult(
        NAME,
        "Selector quality (Fig. 4): recall, RSU-occluded and RSU-hidden recall vs K_cav, locale-b",
        rows,
        summary,
        paper={
            f"random_rsu_occluded_recall_k{k4}": 0.283,
            f"oracle_rsu_occluded_recall_k{k4}": 0.365,
            f"occlusion-aware_rsu_occluded_recall_k{k4}": 0.354,
            "static_all_rsu_occluded_recall": 0.349,
            f"gap_closed_k{k4}": 0.87,
            f"eq2_gap_closed_k{k4}": 0.87,
        },
        notes=[
            "Recall at a 1.5 m centre distance against in-locale objects with >= 3 returns "
            "on any cooperating agent; RSU-occluded = 3D line of sight from the RSU blocked; "
            "RSU-hidden = no RSU return (the point-count flag; *_hidden_* figures).",
            "occlusion-aware: greedy PSM evidence in the RSU's blind cells (the edge's "
            "selector); eq2-top-k: the paper's eq. 2 as written (top K by score).",
            f"Random is the mean of {size.random_repeats} independent draws.",
            f"Pooled over locale-b traffic seeds {scenarios[0].seed}-{scenarios[-1].seed}; "
            "*_seed_min/max: the range of the per-seed gap closures; *_ci_lo/hi: a 90 % "
            "percentile interval of the pooled closure with the seeds resampled (the seed, "
            "one parking layout, is the independent unit).",
            "shadow-aware (not in the paper's figure): greedy coverage of the RSU's "
            "geometric shadow, the kind of selector the authors' code deploys.",
        ],
    )
