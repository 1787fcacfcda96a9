"""What an experiment returns, and the aggregations every experiment shares."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from conductor.eval.run_locale import UpdateRow
from conductor.network.aoi import AOI_BOUND_MS


@dataclass
class ExperimentResult:
    """rows: the figure's or table's data (one dict per point, written as CSV);
    summary: headline figures; paper: the paper's value for a summary key, where
    the paper gives one; notes: how to read it, what differs; tables: further
    tables printed whole (rows stays the CSV's and is cut at 40 in the Markdown)."""

    name: str
    title: str
    rows: list[dict[str, Any]]
    summary: dict[str, float]
    paper: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    # further tables the report prints whole, by title (e.g. the paper's Table 6)
    tables: dict[str, list[dict[str, Any]]] = field(default_factory=dict)


def steady(rows: list[UpdateRow], warmup: int) -> list[UpdateRow]:
    """The updates after the first ``warmup`` of a cell (tracker warm-up left out)."""
    return rows[warmup:]


def recall(rows: list[UpdateRow], detections: bool = True) -> tuple[float, float]:
    """Pooled total and RSU-occluded recall (weighted by ground-truth counts).

    ``detections``: of each update's fused detections (the perception result the
    paper's recall figures report); otherwise of the published tracks.
    """
    gt = np.array([r.gt for r in rows], float)
    occ = np.array([r.gt_occluded for r in rows], float)
    if detections:
        rec = np.array([r.det_recall for r in rows], float)
        orec = np.array([r.det_occluded_recall for r in rows], float)
    else:
        rec = np.array([r.recall for r in rows], float)
        orec = np.array([r.occluded_recall for r in rows], float)
    total = float(np.nansum(rec * gt) / gt[np.isfinite(rec)].sum()) if gt.sum() else float("nan")
    hidden = float(np.nansum(np.nan_to_num(orec) * occ) / occ.sum()) if occ.sum() else float("nan")
    return total, hidden


def timing(rows: list[UpdateRow], bound_ms: float = AOI_BOUND_MS) -> dict[str, float]:
    """Edge mean/p95, AoI mean/p95 and envelope compliance of a set of updates."""
    if not rows:
        nan = float("nan")
        return {
            "edge_mean_ms": nan,
            "edge_p95_ms": nan,
            "aoi_mean_ms": nan,
            "aoi_p95_ms": nan,
            "compliance": nan,
            "updates": 0.0,
        }
    edge = np.array([r.edge_ms for r in rows])
    aoi = np.array([r.aoi_ms for r in rows])
    return {
        "edge_mean_ms": float(edge.mean()),
        "edge_p95_ms": float(np.percentile(edge, 95)),
        "aoi_mean_ms": float(aoi.mean()),
        "aoi_p95_ms": float(np.percentile(aoi, 95)),
        "compliance": float(np.mean(aoi <= bound_ms)),
        "updates": float(len(rows)),
    }


def hidden_recall(rows: list[UpdateRow]) -> float:
    """Pooled detection recall of the RSU-hidden objects (no RSU return: the
    point-count flag, kept beside the line-of-sight one)."""
    n = np.array([r.gt_hidden for r in rows], float)
    rec = np.nan_to_num(np.array([r.det_hidden_recall for r in rows], float))
    return float(np.sum(rec * n) / n.sum()) if n.sum() else float("nan")


def gap_closure(selector: float, random: float, oracle: float) -> float:
    """Share of the random→oracle gap the selector closes (NaN when there is no gap)."""
    gap = oracle - random
    return float((selector - random) / gap) if abs(gap) > 1e-12 else float("nan")


def seed_bootstrap_gap_closure(
    selector: np.ndarray,
    random: np.ndarray,
    oracle: np.ndarray,
    weight: np.ndarray,
    rng: np.random.Generator,
    draws: int = 2000,
    level: float = 0.90,
) -> tuple[float, float]:
    """Percentile interval of the pooled gap closure when the seeds are resampled.

    Each argument is per seed: the three recalls and the ground-truth count they are
    pooled with (a seed's frames share one parking layout, so the seed, not the
    frame, is the independent unit). Draws with no gap are left out; NaN when none
    is left.
    """
    w = np.asarray(weight, float)
    recalls = np.nan_to_num(np.stack([selector, random, oracle]).astype(float)) * w
    if len(w) == 0 or w.sum() <= 0:
        return float("nan"), float("nan")
    idx = rng.integers(0, len(w), size=(draws, len(w)))
    tot = w[idx].sum(axis=1)
    pooled = recalls[:, idx].sum(axis=2) / np.where(tot > 0, tot, np.nan)
    gap = pooled[2] - pooled[1]
    ok = np.isfinite(gap) & (np.abs(gap) > 1e-12)
    if not ok.any():
        return float("nan"), float("nan")
    closed = (pooled[0, ok] - pooled[1, ok]) / gap[ok]
    tail = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(closed, [tail, 100.0 - tail])
    return float(lo), float(hi)


N_BINS: tuple[tuple[int, int], ...] = ((4, 7), (8, 11), (12, 15), (16, 19), (20, 23), (24, 33))


def n_bin(n: int) -> str:
    for lo, hi in N_BINS:
        if lo <= n <= hi:
            return f"{lo}-{hi}"
    return f"<{N_BINS[0][0]}" if n < N_BINS[0][0] else f">{N_BINS[-1][1]}"
