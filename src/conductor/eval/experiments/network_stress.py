"""Fixed vs network-adaptive compute target under longer and shorter network tails
(issue #20, §6's named limit).

Joint on locale-a (``Size.controller_frames``) with D fixed at 130 ms and with the
network-adaptive D_t, under three conditions (``conductor.network.conditions``):
``stressed`` (uplink p95 ×3, multicast downlink 40 ms + 5 % loss), ``default`` and
``calm`` (uplink tails halved). Under stress a fixed D lets the AoI pass its bound;
the adaptive one buys the time back. When the network is calm the adaptive one
spends the slack on fusion.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from conductor.control.controller import ControllerConfig
from conductor.eval.experiments.cells import CellResult, CellSpec
from conductor.eval.experiments.result import ExperimentResult, recall, steady, timing
from conductor.eval.experiments.size import Size
from conductor.network.conditions import CONDITIONS

NAME = "network_stress"
MODES = ("fixed", "network")


def _spec(size: Size, profile: str, network: str, mode: str) -> CellSpec:
    sc = replace(size.locale_a(), frames=size.controller_frames)
    cfg = ControllerConfig(deadline_mode=mode)  # type: ignore[arg-type]
    return CellSpec(sc, "joint", None, profile, controller=cfg, network=network)


def cells(size: Size, profile: str) -> list[CellSpec]:
    return [_spec(size, profile, n, m) for n in CONDITIONS for m in MODES]


def build(size: Size, results: dict[CellSpec, CellResult], profile: str) -> ExperimentResult:
    rows: list[dict[str, Any]] = []
    summary: dict[str, float] = {}
    for n in CONDITIONS:
        for m in MODES:
            upd = steady(results[_spec(size, profile, n, m)].rows, size.warmup)
            t = timing(upd)
            _, occ = recall(upd)
            d = np.array([u.deadline_ms for u in upd]) if upd else np.array([np.nan])
            k = float(np.mean([u.k_cav for u in upd])) if upd else float("nan")
            rows.append(
                {
                    "network": n,
                    "deadline": m,
                    "deadline_mean_ms": float(np.nanmean(d)),
                    "k_cav_mean": k,
                    "aoi_p95_ms": t["aoi_p95_ms"],
                    "compliance": t["compliance"],
                    "rsu_occluded_recall": occ,
                }
            )
            summary[f"{n}_{m}_compliance"] = t["compliance"]
            summary[f"{n}_{m}_rsu_occluded_recall"] = occ
            summary[f"{n}_{m}_deadline_mean_ms"] = float(np.nanmean(d))
    return ExperimentResult(
        NAME,
        "Network stress (issue #20): Joint with a fixed and a network-adaptive compute target",
        rows,
        summary,
        notes=[
            f"Locale-a, {size.controller_frames} frames, seed {size.seed}, profile {profile}. "
            "stressed: uplink p95 x3, multicast downlink 40 ms mean + 5 % loss; calm: uplink "
            "p95 halfway to its mean.",
        ],
    )
