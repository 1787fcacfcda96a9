"""Uplink and downlink models (DESIGN.md §4.6). Pure and seeded: every draw takes a
``np.random.Generator``.

* :class:`Uplink`: one Uu bearer per contributor; delay and packet reception ratio
  from a :class:`DelayTable` keyed by the number of active uplinks and the payload.
  A cycle waits for its slowest *received* contributor; lost packets are absent.
* :class:`MulticastDownlink`: one NR-MBS transmission per update, the same delay for
  every recipient (~9 ms; 20 and 40 ms pessimistic variants), independent drops.
* :class:`UnicastDownlink`: the per-recipient counterfactual from its own table.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from conductor.core.errors import ConfigError
from conductor.network.delay_table import DelayTable, lognormal_from_mean_p95, packaged_table


@dataclass(frozen=True)
class UplinkDraw:
    """delays_ms (K,) per contributor (NaN where lost); received (K,) bool."""

    delays_ms: np.ndarray
    received: np.ndarray

    @property
    def wait_ms(self) -> float:
        """The delay the cycle waits for: its slowest received contributor."""
        got = self.delays_ms[self.received]
        return float(got.max()) if got.size else 0.0


@dataclass(frozen=True)
class Uplink:
    table: DelayTable = field(default_factory=lambda: packaged_table("uplink_default"))

    def send(self, n_active: int, payload_bytes: float, rng: np.random.Generator) -> float:
        """One packet's delay in ms at ``n_active`` uplinks; NaN when it is lost."""
        if n_active < 1:
            raise ConfigError(f"n_active must be >= 1, got {n_active}")
        point = self.table.lookup(n_active, float(payload_bytes))
        delay = float(lognormal_from_mean_p95(point.mean_ms, point.p95_ms, rng))
        return delay if rng.uniform() < point.prr else float("nan")

    def draw(
        self, n_active: int, payload_bytes: float | np.ndarray, rng: np.random.Generator
    ) -> UplinkDraw:
        """Delays and receptions of ``n_active`` contributors sending concurrently."""
        if n_active < 1:
            raise ConfigError(f"n_active must be >= 1, got {n_active}")
        sizes = np.broadcast_to(np.asarray(payload_bytes, float), (n_active,))
        delays = np.array([self.send(n_active, float(size), rng) for size in sizes])
        return UplinkDraw(delays, np.isfinite(delays))


def check_prr(prr: float) -> float:
    if not 0.0 <= prr <= 1.0 or not np.isfinite(prr):
        raise ConfigError(f"PRR must lie in [0, 1], got {prr}")
    return float(prr)


@dataclass(frozen=True)
class DownlinkDraw:
    delay_ms: float
    delivered: bool


@dataclass(frozen=True)
class MulticastDownlink:
    """NR-MBS: one transmission per update, independent of the recipient count."""

    mean_ms: float = 9.0
    p95_ms: float = 10.5
    prr: float = 1.0

    def __post_init__(self) -> None:
        check_prr(self.prr)
        if not 0 < self.mean_ms < self.p95_ms:
            raise ConfigError("multicast downlink needs 0 < mean_ms < p95_ms")

    def draw(self, recipients: int, payload_bytes: float, rng: np.random.Generator) -> DownlinkDraw:
        if recipients < 1:
            raise ConfigError(f"recipients must be >= 1, got {recipients}")
        if payload_bytes < 0:
            raise ConfigError(f"payload must be >= 0 bytes, got {payload_bytes}")
        delay = float(lognormal_from_mean_p95(self.mean_ms, self.p95_ms, rng))
        return DownlinkDraw(delay, bool(rng.uniform() < self.prr))


MULTICAST_VARIANTS = {
    "mbs-9": MulticastDownlink(9.0, 10.5),
    "mbs-20": MulticastDownlink(20.0, 23.0),
    "mbs-40": MulticastDownlink(40.0, 46.0),
}


@dataclass(frozen=True)
class UnicastDownlink:
    """Per-recipient Uu unicast; a recipient's delay grows with the recipient count."""

    table: DelayTable = field(default_factory=lambda: packaged_table("downlink_unicast"))

    def draw(self, recipients: int, payload_bytes: float, rng: np.random.Generator) -> DownlinkDraw:
        point = self.table.lookup(recipients, payload_bytes)
        delay = float(lognormal_from_mean_p95(point.mean_ms, point.p95_ms, rng))
        return DownlinkDraw(delay, bool(rng.uniform() < point.prr))
