"""Age of Information, composed per update from sampled terms (never a sum of means).

AoI = t_consume − t_represent, where t_represent is the sensing time of the oldest
fused input. One update's AoI is the sum of

  contributor backbone (max over selected contributors)
+ uplink (the slowest received selected contributor, at K active uplinks)
+ edge compute (measured, passed in)
+ serialize + downlink + deserialize
+ planner consume lag (uniform on [0, 50) ms, or exact from a planner phase)
+ 50 ms for every consecutive dropped publish (the planner reuses its last model).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from conductor.core.errors import ConfigError
from conductor.network.delay_table import lognormal_from_mean_p95
from conductor.network.links import DownlinkDraw, MulticastDownlink, Uplink

PLANNER_PERIOD_MS = 50.0
AOI_BOUND_MS = 300.0


class Downlink(Protocol):
    def draw(
        self, recipients: int, payload_bytes: float, rng: np.random.Generator
    ) -> DownlinkDraw: ...


@dataclass(frozen=True)
class AoISample:
    """One update's AoI and its decomposition, milliseconds."""

    backbone: float
    uplink: float
    edge: float
    serialize: float
    downlink: float
    deserialize: float
    consume: float
    drop_penalty: float
    received_contributors: int

    @property
    def total(self) -> float:
        return (
            self.backbone
            + self.uplink
            + self.edge
            + self.serialize
            + self.downlink
            + self.deserialize
            + self.consume
            + self.drop_penalty
        )

    def terms(self) -> dict[str, float]:
        return {
            "backbone": self.backbone,
            "uplink": self.uplink,
            "edge": self.edge,
            "serialize": self.serialize,
            "downlink": self.downlink,
            "deserialize": self.deserialize,
            "consume": self.consume,
            "drop_penalty": self.drop_penalty,
        }


@dataclass(frozen=True)
class AoIModel:
    """Everything but the edge compute, which each update brings.

    backbone_mean_ms / backbone_p95_ms: a contributor's on-board encoder time (not
    given by the paper; an in-vehicle GPU figure of the same order as the A10's).
    """

    uplink: Uplink = field(default_factory=Uplink)
    downlink: Downlink = field(default_factory=MulticastDownlink)
    payload_bytes: float = 16896.0
    world_model_bytes: float = 13000.0
    backbone_mean_ms: float = 15.0
    backbone_p95_ms: float = 20.0
    serialize_ms: float = 3.0
    deserialize_ms: float = 3.0
    planner_period_ms: float = PLANNER_PERIOD_MS
    rsu_wired: bool = False  # True: the RSU reaches the edge by wire (no uplink term)

    def compose(
        self,
        edge_ms: float,
        contributors: int,
        rng: np.random.Generator,
        recipients: int = 1,
        backbone_ms: np.ndarray | None = None,
        serialize_ms: float | None = None,
        deserialize_ms: float | None = None,
        planner_phase_ms: float | None = None,
    ) -> AoISample:
        """Sample one update's AoI.

        contributors: K, the agents fused this update (RSU included).
        backbone_ms: measured per-contributor encoder times (else sampled).
        planner_phase_ms: the recipient planner's tick offset in [0, period); with it
        the consume lag is exact (time from arrival to the next tick), else uniform.
        """
        if contributors < 1:
            raise ConfigError(f"contributors must be >= 1, got {contributors}")
        if not np.isfinite(edge_ms) or edge_ms < 0:
            raise ConfigError(f"edge_ms must be a finite time >= 0, got {edge_ms}")
        if backbone_ms is None:
            backbone = lognormal_from_mean_p95(
                self.backbone_mean_ms, self.backbone_p95_ms, rng, contributors
            )
        else:
            backbone = np.asarray(backbone_ms, float)
        radio = contributors - 1 if self.rsu_wired else contributors
        if radio >= 1:
            up = self.uplink.draw(radio, self.payload_bytes, rng)
            uplink_ms, received = up.wait_ms, int(up.received.sum())
            if self.rsu_wired:
                received += 1
        else:
            uplink_ms, received = 0.0, contributors
        ser = self.serialize_ms if serialize_ms is None else serialize_ms
        deser = self.deserialize_ms if deserialize_ms is None else deserialize_ms
        upstream = float(np.max(backbone)) + uplink_ms + edge_ms + ser
        downlink, consume, drop = self.delivery(upstream, recipients, rng, deser, planner_phase_ms)
        return AoISample(
            backbone=float(np.max(backbone)),
            uplink=uplink_ms,
            edge=float(edge_ms),
            serialize=float(ser),
            downlink=downlink,
            deserialize=float(deser),
            consume=consume,
            drop_penalty=drop,
            received_contributors=received,
        )

    def delivery(
        self,
        upstream_ms: float,
        recipients: int,
        rng: np.random.Generator,
        deserialize_ms: float | None = None,
        planner_phase_ms: float | None = None,
    ) -> tuple[float, float, float]:
        """(downlink, consume lag, drop penalty) ms of one publish.

        ``upstream_ms``: the AoI accrued before the downlink (backbone + uplink + edge +
        serialize). A lost publish, and each following one until a publish arrives,
        costs one planner period. Used by ``compose`` and to recompose a recorded
        trace under another downlink (the sensitivity studies).
        """
        deser = self.deserialize_ms if deserialize_ms is None else deserialize_ms
        down = self.downlink.draw(recipients, self.world_model_bytes, rng)
        prr = getattr(self.downlink, "prr", None)
        misses = 0
        if not down.delivered:  # this publish and the following ones until one arrives
            p = prr if prr is not None else 0.5
            misses = 1 + (int(rng.geometric(p)) - 1 if p > 0 else 0)
        if planner_phase_ms is None:
            consume = float(rng.uniform(0.0, self.planner_period_ms))
        else:
            before_consume = upstream_ms + down.delay_ms + deser
            consume = float((planner_phase_ms - before_consume) % self.planner_period_ms)
        return down.delay_ms, consume, misses * self.planner_period_ms


def compliance(aoi_ms: np.ndarray, bound_ms: float | np.ndarray = AOI_BOUND_MS) -> float:
    """Share of updates whose AoI stays inside the bound (envelope compliance)."""
    aoi = np.asarray(aoi_ms, float)
    if aoi.size == 0:
        return float("nan")
    return float(np.mean(aoi <= bound_ms))


def speed_bound_ms(
    speed_mps: float | np.ndarray, reserve_m: float = 4.0, cap_ms: float = AOI_BOUND_MS
) -> np.ndarray:
    """AoI bound that keeps ``reserve_m`` of travel: 143 ms at 28 m/s, capped at 300 ms."""
    v = np.asarray(speed_mps, float)
    if np.any(v < 0) or not np.all(np.isfinite(v)):
        raise ConfigError("speeds must be finite and >= 0")
    with np.errstate(divide="ignore"):
        return np.minimum(cap_ms, np.where(v > 0, 1000.0 * reserve_m / v, np.inf))
