"""Table 5 and §5.7: the Joint trace recomposed under other downlinks.

Joint (the project's controller) and joint-paper (Algorithm 1 as written) side by
side. Every update of each on dense locale-a keeps its backbone, uplink, skew, edge and
serialize terms; the downlink, the planner consume lag and the drop penalty are
redrawn under (a) multicast delivery ratios 1.00/0.95/0.90/0.85, (b) 9/20/40 ms
multicast and (c) per-recipient unicast to every CAV (the counterfactual). Each
variant is drawn ``draws`` times over the trace so the tail is well sampled.
"""

from __future__ import annotations

import numpy as np

from conductor.eval.experiments import ablation
from conductor.eval.experiments.cells import CellResult, CellSpec
from conductor.eval.experiments.result import ExperimentResult, steady
from conductor.eval.experiments.size import Size
from conductor.eval.run_locale import UpdateRow
from conductor.network.aoi import AOI_BOUND_MS, AoIModel
from conductor.network.links import MULTICAST_VARIANTS, MulticastDownlink, UnicastDownlink

NAME = "network_sensitivity"
PRRS = (1.0, 0.95, 0.90, 0.85)
DRAWS = 20
POLICIES = ("joint", "joint-paper")  # the summary's unprefixed keys are Joint's


def cells(size: Size, profile: str) -> list[CellSpec]:
    return [ablation.spec_of(size, p, profile) for p in POLICIES]


def recompose(rows, model: AoIModel, rng: np.random.Generator, draws: int = DRAWS) -> np.ndarray:
    """AoI of every update with the downlink side redrawn ``draws`` times."""
    out = []
    for _ in range(draws):
        for r in rows:
            upstream = (
                r.aoi_backbone_ms + r.aoi_uplink_ms + r.aoi_skew_ms + r.edge_ms + model.serialize_ms
            )
            recipients = max(r.n_agents - 1, 1)
            down, consume, drop = model.delivery(upstream, recipients, rng)
            out.append(upstream + down + model.deserialize_ms + consume + drop)
    return np.array(out)


def build(size: Size, results: dict[CellSpec, CellResult], profile: str) -> ExperimentResult:
    rows: list[dict] = []
    summary: dict[str, float] = {}
    notes = []
    for policy in POLICIES:
        upd = steady(results[ablation.spec_of(size, policy, profile)].rows, size.warmup)
        prefix = "" if policy == "joint" else f"{policy}_"
        rows += _variants(upd, policy, prefix, summary, np.random.default_rng(size.seed + 55))
        n_mean = float(np.mean([u.n_agents for u in upd])) if upd else float("nan")
        notes.append(
            f"Trace: {len(upd)} {policy} updates on locale-a (mean N {n_mean:.1f}), each "
            f"recomposed {DRAWS} times per variant."
        )
    notes.append(
        "Unicast goes to every CAV (N − 1 recipients) with the table's per-recipient "
        "delay and delivery ratio. Figures without a prefix are Joint's; joint-paper's "
        "carry its name."
    )
    return ExperimentResult(
        NAME,
        "Network sensitivity (Table 5, §5.7): Joint and joint-paper on locale-a under "
        "downlink loss, slower multicast and unicast",
        rows,
        summary,
        paper=PAPER,
        notes=notes,
    )


def _variants(
    upd: list[UpdateRow],
    policy: str,
    prefix: str,
    summary: dict[str, float],
    rng: np.random.Generator,
) -> list[dict]:
    """One policy's trace under every downlink variant (rows; figures into ``summary``)."""
    rows = []
    variants: list[tuple[str, str, AoIModel]] = [
        ("loss", f"prr={prr:.2f}", AoIModel(downlink=MulticastDownlink(9.0, 10.5, prr)))
        for prr in PRRS
    ]
    variants += [
        ("multicast", name, AoIModel(downlink=d)) for name, d in MULTICAST_VARIANTS.items()
    ]
    variants.append(("unicast", "unicast", AoIModel(downlink=UnicastDownlink())))
    for part, label, model in variants:
        if not upd:
            continue
        aoi = recompose(upd, model, rng)
        p95 = float(np.percentile(aoi, 95))
        comp = float(np.mean(aoi <= AOI_BOUND_MS))
        rows.append(
            {
                "policy": policy,
                "part": part,
                "variant": label,
                "aoi_p95_ms": p95,
                "compliance": comp,
                "samples": len(aoi),
            }
        )
        summary[f"{prefix}{label}_aoi_p95_ms"] = p95
        summary[f"{prefix}{label}_compliance"] = comp
    return rows


PAPER = {
    "prr=1.00_aoi_p95_ms": 220.0,
    "prr=1.00_compliance": 1.0,
    "prr=0.95_aoi_p95_ms": 225.0,
    "prr=0.95_compliance": 0.999,
    "prr=0.90_aoi_p95_ms": 231.0,
    "prr=0.90_compliance": 0.998,
    "prr=0.85_aoi_p95_ms": 238.0,
    "prr=0.85_compliance": 0.995,
    "mbs-20_aoi_p95_ms": 244.0,
    "mbs-40_aoi_p95_ms": 264.0,
}
