"""Age of Information: the age of the messages an update actually fused, at consumption.

AoI = t_consume − t_represent, where t_represent is the sensing time of the oldest
fused input. Each contributor message makes one :class:`~conductor.network.transport.Trip`
(encoder time + one uplink draw: that draw decides whether and when the message
reaches the edge *and* is its uplink age). An update's AoI is composed from the trips
of the messages it fused:

  backbone + uplink of the last fused message to arrive (the edge starts when it is in)
+ skew: how much older the oldest fused input is than that message (0 within a frame)
+ edge compute (measured or modelled, passed in)
+ serialize + downlink + deserialize
+ planner consume lag (uniform on [0, 50) ms, or exact from a planner phase)
+ 50 ms for every consecutive dropped publish (the planner reuses its last model).

Every term is a draw of this update, never a mean.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.errors import ConfigError
from conductor.network.delay_table import lognormal_from_mean_p95
from conductor.network.links import DownlinkDraw, MulticastDownlink, Uplink
from conductor.network.transport import Trip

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
    skew: float
    edge: float
    serialize: float
    downlink: float
    deserialize: float
    consume: float
    drop_penalty: float

    @property
    def total(self) -> float:
        return sum(self.terms().values())

    @property
    def upstream(self) -> float:
        """The age when the world model leaves the edge (before the downlink)."""
        return self.backbone + self.uplink + self.skew + self.edge + self.serialize

    def terms(self) -> dict[str, float]:
        return {
            "backbone": self.backbone,
            "uplink": self.uplink,
            "skew": self.skew,
            "edge": self.edge,
            "serialize": self.serialize,
            "downlink": self.downlink,
            "deserialize": self.deserialize,
            "consume": self.consume,
            "drop_penalty": self.drop_penalty,
        }


@dataclass(frozen=True)
class AoIModel:
    """The network and timing terms around the edge compute.

    backbone_mean_ms / backbone_p95_ms: a contributor's on-board encoder time (not
    given by the paper; an in-vehicle GPU figure of the same order as the A10's).
    rsu_wired: the RSU reaches the edge by wire (its uplink term is 0, never lost).
    """

    uplink: Uplink = field(default_factory=Uplink)
    downlink: Downlink = field(default_factory=MulticastDownlink)
    world_model_bytes: float = 13000.0
    backbone_mean_ms: float = 15.0
    backbone_p95_ms: float = 20.0
    serialize_ms: float = 3.0
    deserialize_ms: float = 3.0
    planner_period_ms: float = PLANNER_PERIOD_MS
    rsu_wired: bool = False

    def trips(
        self, messages: Sequence[FeatureMessage], n_active: int, rng: np.random.Generator
    ) -> list[Trip]:
        """Each message's encoder time and uplink draw (at ``n_active`` uplinks, its own
        payload size); a lost message has a NaN uplink and never arrives."""
        if not messages:
            return []
        backbone = lognormal_from_mean_p95(
            self.backbone_mean_ms, self.backbone_p95_ms, rng, len(messages)
        )
        trips = []
        for msg, bb in zip(messages, np.atleast_1d(backbone), strict=True):
            if self.rsu_wired and msg.kind == AgentKind.RSU:
                up = 0.0
            else:
                up = self.uplink.send(max(n_active, 1), len(msg.payload), rng)
            trips.append(Trip(msg, float(bb), up))
        return trips

    def compose(
        self,
        fused: Sequence[Trip],
        edge_ms: float,
        rng: np.random.Generator,
        recipients: int = 1,
        serialize_ms: float | None = None,
        deserialize_ms: float | None = None,
        planner_phase_ms: float | None = None,
    ) -> AoISample:
        """The AoI of an update that fused the messages of ``fused`` (all arrived).

        planner_phase_ms: the recipient planner's tick offset in [0, period); with it
        the consume lag is exact (time from arrival to the next tick), else uniform.
        """
        if not fused or any(not t.arrived for t in fused):
            raise ConfigError("an update fuses at least one message, and only arrived ones")
        if not np.isfinite(edge_ms) or edge_ms < 0:
            raise ConfigError(f"edge_ms must be a finite time >= 0, got {edge_ms}")
        last = max(fused, key=lambda t: t.arrival)
        t_represent = min(t.message.t_sense for t in fused)
        skew = (last.message.t_sense - t_represent) * 1e3
        ser = self.serialize_ms if serialize_ms is None else serialize_ms
        deser = self.deserialize_ms if deserialize_ms is None else deserialize_ms
        upstream = last.backbone_ms + last.uplink_ms + skew + edge_ms + ser
        downlink, consume, drop = self.delivery(upstream, recipients, rng, deser, planner_phase_ms)
        return AoISample(
            backbone=last.backbone_ms,
            uplink=last.uplink_ms,
            skew=float(skew),
            edge=float(edge_ms),
            serialize=float(ser),
            downlink=downlink,
            deserialize=float(deser),
            consume=consume,
            drop_penalty=drop,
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
