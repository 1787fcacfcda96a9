"""Joint against the best fixed configuration chosen in hindsight (issue #20).

Per scenario (locale-a, locale-b and sweep locales, ``Size.controller_frames`` each,
one cost profile): every fixed K_cav of the occlusion-aware selector, "all" being every
CAV inside its distance gate (``fixed-all``); the reference is the one with the
highest RSU-occluded recall (of the detections) among those that keep every update's
AoI within 300 ms. Static-all (every CAV, the gate's outside too) is reported beside
them but is not a candidate: the issue's set is the occlusion-aware selector's.
Joint (the project's controller) and joint-paper (Algorithm 1 as the paper writes
it) run beside them.
Joint should keep 100 % compliance and come within 0.02 of the reference, and beat
joint-paper wherever that is more than 0.02 below it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from conductor.eval.experiments.cells import CellResult, CellSpec, Scenario
from conductor.eval.experiments.result import ExperimentResult, recall, steady, timing
from conductor.eval.experiments.size import Size
from conductor.eval.run_locale import estimate_errors

NAME = "controller_hindsight"
FIXED_K = (0, 1, 2, 3, 4, 6, 8, 12)
ALL_IN_GATE = 1024  # "fixed-all": the selector's K_cav capped by the CAVs in its gate
ADAPTIVE = ("joint", "joint-paper")


def best_compliant(figures: dict[str, tuple[float, float]]) -> str | None:
    """The reference of the hindsight comparison: among fixed configurations
    ``name -> (AoI compliance as a fraction, RSU-occluded recall)``, the one with the
    highest recall among those that keep every update within the bound (ties: the
    first); None if none does."""
    ok = {n: r for n, (c, r) in figures.items() if c >= 1.0 and np.isfinite(r)}
    return max(ok, key=ok.__getitem__, default=None)


def _specs(sc: Scenario, profile: str) -> dict[str, CellSpec]:
    out = {f"fixed-{k}": CellSpec(sc, "occlusion-aware", k, profile) for k in FIXED_K}
    out["fixed-all"] = CellSpec(sc, "occlusion-aware", ALL_IN_GATE, profile)
    out["static-all"] = CellSpec(sc, "static-all", None, profile)
    out.update({p: CellSpec(sc, p, None, profile) for p in ADAPTIVE})
    return out


def cells(size: Size, profile: str) -> list[CellSpec]:
    return [s for sc in size.controller_scenarios() for s in _specs(sc, profile).values()]


def build(size: Size, results: dict[CellSpec, CellResult], profile: str) -> ExperimentResult:
    rows: list[dict[str, Any]] = []
    summary: dict[str, float] = {}
    shortfalls, beats = [], []
    for sc in size.controller_scenarios():
        figures = {}
        for name, spec in _specs(sc, profile).items():
            upd = steady(results[spec].rows, size.warmup)
            t = timing(upd)
            _, occ = recall(upd)
            _, occ_trk = recall(upd, detections=False)
            figures[name] = {
                "compliance": t["compliance"],
                "occ": occ,
                "occ_tracks": occ_trk,
                "k": float(np.mean([u.k_cav for u in upd])) if upd else float("nan"),
            }
        best = best_compliant(
            {n: (f["compliance"], f["occ"]) for n, f in figures.items() if n.startswith("fixed")}
        )
        ref = figures[best]["occ"] if best else float("nan")
        for name, f in figures.items():
            rows.append(
                {
                    "scenario": sc.name,
                    "cell": name,
                    "best_fixed": name == best,
                    "k_cav_mean": f["k"],
                    "compliance": f["compliance"],
                    "rsu_occluded_recall": f["occ"],
                    "track_rsu_occluded_recall": f["occ_tracks"],
                    "below_best": ref - f["occ"],
                }
            )
        for policy in ADAPTIVE:  # |M̂ − M| of both estimators, for the K_cav each chose
            upd = steady(results[_specs(sc, profile)[policy]].rows, size.warmup)
            for key, value in estimate_errors(upd).items():
                if not key.startswith("m_hat_err"):
                    summary[f"{sc.name}_{policy}_{key}"] = value
        joint, paper = figures["joint"], figures["joint-paper"]
        summary[f"{sc.name}_best_fixed_recall"] = ref
        summary[f"{sc.name}_joint_recall"] = joint["occ"]
        summary[f"{sc.name}_joint_compliance"] = joint["compliance"]
        summary[f"{sc.name}_joint_paper_recall"] = paper["occ"]
        shortfalls.append(ref - joint["occ"])
        if ref - paper["occ"] > 0.02:
            beats.append(joint["occ"] > paper["occ"])
    summary["joint_max_shortfall"] = float(np.nanmax(shortfalls)) if shortfalls else np.nan
    summary["joint_beats_paper_where_paper_falls_short"] = (
        float(np.mean(beats)) if beats else float("nan")
    )
    return ExperimentResult(
        NAME,
        "Joint vs the best fixed K_cav in hindsight (issue #20): RSU-occluded recall "
        "at 100 % AoI compliance",
        rows,
        summary,
        notes=[
            f"Scenarios of {size.controller_frames} frames, seed {size.seed}, profile "
            f"{profile}; fixed K_cav ∈ {FIXED_K} and all (inside the 50 m gate) with the "
            "occlusion-aware selector; static-all (no gate) beside them, not a candidate. "
            "Recall of the fused detections (the track recall is in the CSV).",
            "joint: union track estimate, joint utility, network-adaptive D, per-stage "
            "refit; joint-paper: Algorithm 1 as the paper writes it (fixed D = 130 ms).",
        ],
    )
