"""Table 4, prediction quality by source under Joint on locale-a.

Every forecast the world model carries is scored against the matched vehicle's true
future (tracks matched to ground truth within 1.5 m): minimum over the modes for
fresh and cached MTR forecasts (CMP's protocol), the single mode for linear and
stationary ones. Fresh, cached and linear rows are moving tracks (v ≥ 2 m/s); the
stationary row is the slow ones. Horizons past the recorded future are skipped.
"""

from __future__ import annotations

import numpy as np

from conductor.core.contracts import PredictionSource
from conductor.eval.experiments import ablation
from conductor.eval.experiments.cells import HORIZONS_S, CellResult, CellSpec
from conductor.eval.experiments.result import ExperimentResult, steady
from conductor.eval.experiments.size import Size

NAME = "prediction_by_source"
SOURCE_NAMES = {
    int(PredictionSource.FRESH): "fresh",
    int(PredictionSource.CACHED): "cached",
    int(PredictionSource.LINEAR): "linear",
    int(PredictionSource.STATIONARY): "stationary",
}


def cells(size: Size, profile: str) -> list[CellSpec]:
    return [ablation.spec_of(size, "joint", profile)]


def build(size: Size, results: dict[CellSpec, CellResult], profile: str) -> ExperimentResult:
    cell = results[ablation.spec_of(size, "joint", profile)]
    kept = steady(cell.rows, size.warmup)
    first = kept[0].frame if kept else float("inf")
    preds = [p for p in cell.predictions if p.frame >= first]  # warm-up left out
    rows = []
    summary: dict[str, float] = {}
    for source in (
        PredictionSource.FRESH,
        PredictionSource.CACHED,
        PredictionSource.LINEAR,
        PredictionSource.STATIONARY,
    ):
        moving = source != PredictionSource.STATIONARY
        sel = [p for p in preds if p.source == int(source) and p.moving == moving]
        name = SOURCE_NAMES[int(source)]
        row: dict[str, float | str | int] = {"source": name, "n": len(sel)}
        for i, h in enumerate(HORIZONS_S):
            fde = np.array([p.fde[i] for p in sel], float)
            ade = np.array([p.ade[i] for p in sel], float)
            ok = np.isfinite(fde)
            row[f"fde_{h:g}s"] = float(fde[ok].mean()) if ok.any() else float("nan")
            row[f"ade_{h:g}s"] = float(ade[ok].mean()) if ok.any() else float("nan")
            row[f"n_{h:g}s"] = int(ok.sum())
        rows.append(row)
        summary[f"{name}_n"] = float(len(sel))
        for h in HORIZONS_S:
            summary[f"{name}_fde_{h:g}s"] = float(row[f"fde_{h:g}s"])
    total = sum(int(r["n"]) for r in rows)
    summary["stationary_share"] = summary["stationary_n"] / total if total else float("nan")
    return ExperimentResult(
        NAME,
        "Prediction quality by source (Table 4): Joint on locale-a, FDE/ADE at 1/3/5 s",
        rows,
        summary,
        paper={
            "fresh_fde_1s": 3.48,
            "fresh_fde_3s": 4.19,
            "fresh_fde_5s": 4.64,
            "cached_fde_1s": 3.67,
            "cached_fde_3s": 4.32,
            "cached_fde_5s": 4.66,
            "linear_fde_1s": 2.44,
            "linear_fde_3s": 8.96,
            "linear_fde_5s": 8.92,
            "stationary_fde_1s": 0.61,
            "stationary_fde_3s": 0.64,
            "stationary_fde_5s": 0.67,
            "stationary_share": 0.83,
        },
        notes=[
            "n counts scored forecasts; a forecast is scored at a horizon only when the "
            "matched vehicle's future is known that far (the run plus 5.2 s of traffic).",
        ],
    )
