"""Fig. 1, the deadline cliff: the static pipeline's per-stage latency and p95 AoI vs K_cav.

Static pipeline = K_cav CAVs fused (chosen at random; all of them at K_cav = N−1),
fresh prediction for every moving track, on locale-a. The crossing is the K_cav at
which p95 AoI passes the 300 ms bound (linear interpolation between the swept
points; NaN when it never does).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from conductor.eval.experiments.cells import CellResult, CellSpec
from conductor.eval.experiments.result import ExperimentResult, steady, timing
from conductor.eval.experiments.size import Size
from conductor.network.aoi import AOI_BOUND_MS

NAME = "deadline_cliff"
STAGES = ("filter", "decode", "fuse", "detect", "track", "predict", "serialize")


def cells(size: Size, profile: str) -> list[CellSpec]:
    scenario = size.locale_a()
    out = [CellSpec(scenario, "random", k, profile) for k in size.cliff_k]
    return out + [CellSpec(scenario, "static-all", None, profile)]


def crossing(k: np.ndarray, aoi_p95: np.ndarray, bound: float = AOI_BOUND_MS) -> float:
    """First K_cav where the p95 AoI curve reaches ``bound`` (interpolated)."""
    order = np.argsort(k)
    k, y = np.asarray(k, float)[order], np.asarray(aoi_p95, float)[order]
    above = np.nonzero(y > bound)[0]
    if above.size == 0:
        return float("nan")
    i = int(above[0])
    if i == 0:
        return float(k[0])
    return float(k[i - 1] + (bound - y[i - 1]) * (k[i] - k[i - 1]) / (y[i] - y[i - 1]))


def build(size: Size, results: dict[CellSpec, CellResult], profile: str) -> ExperimentResult:
    rows: list[dict[str, Any]] = []
    for spec in cells(size, profile):
        upd = steady(results[spec].rows, size.warmup)
        if not upd:
            continue
        k_mean = float(np.mean([r.k_cav for r in upd]))
        row: dict[str, Any] = {"policy": spec.policy, "k_cav": k_mean}
        for stage in STAGES:
            row[f"{stage}_ms"] = float(np.mean([getattr(r, f"{stage}_ms") for r in upd]))
        row.update(timing(upd))
        row["tracks_mean"] = float(np.mean([r.tracks for r in upd]))
        rows.append(row)
    rows.sort(key=lambda r: r["k_cav"])
    # Cells whose K_cav is capped by the CAVs available repeat a point: keep one.
    unique: dict[float, dict] = {}
    for r in rows:
        unique.setdefault(round(r["k_cav"], 1), r)
    rows = list(unique.values())
    k = np.array([r["k_cav"] for r in rows])
    p95 = np.array([r["aoi_p95_ms"] for r in rows])
    fuse = np.array([r["fuse_ms"] for r in rows])
    slope, intercept = np.polyfit(k, fuse, 1) if len(k) >= 2 else (float("nan"),) * 2
    summary = {
        "aoi_crossing_k_cav": crossing(k, p95),
        "fuse_ms_at_k0": float(fuse[np.argmin(k)]) if len(k) else float("nan"),
        "fuse_ms_at_kmax": float(fuse[np.argmax(k)]) if len(k) else float("nan"),
        "k_cav_max": float(k.max()) if len(k) else float("nan"),
        "fuse_slope_ms_per_cav": float(slope),
        "fuse_intercept_ms": float(intercept),
        "aoi_p95_at_kmax_ms": float(p95[np.argmax(k)]) if len(k) else float("nan"),
    }
    return ExperimentResult(
        NAME,
        "Deadline cliff (Fig. 1): static pipeline per-stage latency and p95 AoI vs K_cav, locale-a",
        rows,
        summary,
        paper={
            "aoi_crossing_k_cav": 18.0,
            "fuse_ms_at_k0": 10.0,
            "fuse_ms_at_kmax": 114.0,
            "k_cav_max": 22.0,
            "fuse_slope_ms_per_cav": 8.0,
            "fuse_intercept_ms": 11.0,
        },
        notes=[
            "Paper: p95 AoI crosses 300 ms between K_cav = 17 and 19 (18 is the midpoint).",
            "Stage times are the cost profile's at each update's N, K_cav, M and fresh count.",
        ],
    )
