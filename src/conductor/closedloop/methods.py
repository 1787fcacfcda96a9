"""The closed loop's methods by name: who makes the world model the ego drives on."""

from __future__ import annotations

from typing import TYPE_CHECKING

from conductor.core.errors import ConfigError

if TYPE_CHECKING:  # the CLI imports the names without the simulator
    from conductor.closedloop.runner import WorldModelSource
    from conductor.closedloop.scenarios import Scenario
    from conductor.closedloop.sensing import SweepEncoder

# oracle: ground truth (delay Δ); static/joint/joint-paper: the feature-level edge;
# late: per-agent detection + object-level merge at the edge (late-paper: every agent
# re-senses each 50 ms; late-wbf: weighted box fusion instead of NMS); ego-only: no
# cooperation; cmp: the ego fuses its neighbours on its own canvas (V2V, no RSU, no edge);
# cmp-range: the same keeping only what the authors' vehicle side keeps (±140.8 m along,
# ±38.4 m across the ego's heading: cmp_source.AUTHORS_EGO_RANGE_M)
METHODS = (
    "oracle", "late", "late-paper", "late-wbf", "static", "joint", "joint-paper", "ego-only",
    "cmp", "cmp-range",
)  # fmt: skip


# The contributors' backbone in the closed loop (PerceptionConfig.encoder_dtype;
# `--encoder-dtype`): bf16 where the CPU has native bf16 kernels, since the loop's cost is
# the encoder (decisions/2026-12-24-bf16-encoder.md). The open-loop results keep fp32.
CLOSED_LOOP_ENCODER_DTYPE = "auto"
# The closed loop's simulated world (`closedloop.scenarios.build`; `--world`): every
# closed-loop figure in docs/results.md so far is the ideal world's.
CLOSED_LOOP_WORLD = "ideal"


def make_source(
    method: str,
    scenario: Scenario,
    delay_ms: float = 0.0,
    oracle_seen_only: bool = False,
    encoder: SweepEncoder | None = None,
) -> WorldModelSource:
    """``encoder``: one sweep memo shared by the runs of one scenario cell and seed
    (None: a fresh one over the shipped perception with the closed loop's defaults,
    ``sensing.shipped_encoder``)."""
    from conductor.closedloop.edge_source import EDGE_POLICIES, edge_source, late_source
    from conductor.closedloop.runner import OracleSource
    from conductor.closedloop.sensing import shipped_encoder

    if method == "oracle":
        return OracleSource(delay_ms / 1e3, oracle_seen_only)
    if method not in METHODS:
        raise ConfigError(f"unknown closed-loop method {method!r} (known: {', '.join(METHODS)})")
    if encoder is None:
        encoder = shipped_encoder(scenario)
    if method in EDGE_POLICIES:
        return edge_source(method, scenario.sim, scenario.seed, encoder=encoder)
    if method in ("late", "late-paper", "late-wbf", "ego-only"):
        return late_source(method, scenario.sim, scenario.seed, encoder=encoder)
    if method in ("cmp", "cmp-range"):
        from conductor.closedloop.cmp_source import AUTHORS_EGO_RANGE_M, CmpSource
        from conductor.eval.edge_setup import shipped_models

        predictor = shipped_models(scenario.sim, scenario.seed)[1]
        reach = AUTHORS_EGO_RANGE_M if method == "cmp-range" else None
        return CmpSource(encoder, predictor, scenario.seed, reach)
    raise AssertionError(f"closed-loop method {method!r} has no source")  # METHODS checked
