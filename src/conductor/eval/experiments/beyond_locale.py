"""§5.8, selection beyond one locale: gap closure across the density sweep.

On every sweep locale, random (mean of independent draws), oracle and the scored
selectors (occlusion-aware, eq. 2 top-K, shadow-aware) at K_cav = 2 and 4 give
RSU-occluded recall; each scored selector's share of the random→oracle gap is
reported per locale. Locales whose gap is near
zero (oracle − random < ``MIN_GAP``) or with few RSU-occluded objects
(< ``MIN_OCCLUDED``) make the ratio unstable and are reported apart, as the paper
does; the median is taken over the rest. Locales below the participation threshold
(median connected CAVs < 8) are marked.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from conductor.eval.experiments.cells import CellResult, CellSpec
from conductor.eval.experiments.result import ExperimentResult, gap_closure, recall, steady
from conductor.eval.experiments.size import Size

NAME = "selection_beyond_one_locale"
MIN_GAP = 0.02
MIN_OCCLUDED = 10
PARTICIPATION = 8  # median connected CAVs
PAPER_GAP = {4: 0.32, 2: 0.22}  # median share of the gap closed, per K_cav
# Scored selectors: (row/summary prefix, policy).
SCORED = (("", "occlusion-aware"), ("eq2_", "eq2-top-k"), ("shadow_", "shadow-aware"))


def cells(size: Size, profile: str) -> list[CellSpec]:
    out = []
    for s in size.sweep():
        for k in size.beyond_k:
            out += [CellSpec(s, "random", k, profile, repeat=r) for r in range(size.random_repeats)]
            out.append(CellSpec(s, "oracle", k, profile))
            out += [CellSpec(s, sel, k, profile) for _, sel in SCORED]
    return out


def build(size: Size, results: dict[CellSpec, CellResult], profile: str) -> ExperimentResult:
    rows: list[dict[str, Any]] = []
    for s in size.sweep():
        for k in size.beyond_k:
            rand = [
                steady(results[CellSpec(s, "random", k, profile, repeat=r)].rows, size.warmup)
                for r in range(size.random_repeats)
            ]
            orc = steady(results[CellSpec(s, "oracle", k, profile)].rows, size.warmup)
            if not orc:
                continue
            r_rand = float(np.nanmean([recall(r)[1] for r in rand]))
            r_orc = recall(orc)[1]
            n_occ = int(sum(u.gt_occluded for u in orc))
            median_cavs = float(np.median([u.n_agents - 1 for u in orc]))
            row = {
                "locale": s.name,
                "k_cav": k,
                "median_cavs": median_cavs,
                "participating": median_cavs >= PARTICIPATION,
                "occluded_objects": n_occ,
                "random": r_rand,
                "oracle": r_orc,
            }
            for prefix, sel in SCORED:
                upd = steady(results[CellSpec(s, sel, k, profile)].rows, size.warmup)
                r_sel = recall(upd)[1]
                row[sel.replace("-", "_")] = r_sel
                row[f"{prefix}gap_closed"] = gap_closure(r_sel, r_rand, r_orc)
            row["stable"] = (r_orc - r_rand) >= MIN_GAP and n_occ >= MIN_OCCLUDED
            rows.append(row)
    summary: dict[str, float] = {"locales": float(len(size.sweep()))}
    for k in size.beyond_k:
        at_k = [r for r in rows if r["k_cav"] == k]
        stable = [r["gap_closed"] for r in at_k if r["stable"]]
        summary[f"median_gap_closed_k{k}"] = float(np.median(stable)) if stable else float("nan")
        summary[f"stable_locales_k{k}"] = float(len(stable))
        for prefix, _ in SCORED[1:]:
            other = [r[f"{prefix}gap_closed"] for r in at_k if r["stable"]]
            summary[f"{prefix}median_gap_closed_k{k}"] = (
                float(np.median(other)) if other else float("nan")
            )
        summary[f"unstable_locales_k{k}"] = float(len(at_k) - len(stable))
        part = [r["gap_closed"] for r in at_k if r["stable"] and r["participating"]]
        summary[f"median_gap_closed_participating_k{k}"] = (
            float(np.median(part)) if part else float("nan")
        )
    return ExperimentResult(
        NAME,
        "Selection beyond one locale (§5.8): random→oracle gap closed across sweep locales",
        rows,
        summary,
        paper={
            "locales": 16.0,
            **{f"median_gap_closed_k{k}": v for k, v in PAPER_GAP.items() if k in size.beyond_k},
        },
        notes=[
            f"Near-zero-denominator locales (gap < {MIN_GAP} or < {MIN_OCCLUDED} RSU-occluded "
            "objects) are counted apart (unstable_locales) and left out of the median.",
        ],
    )
