"""Radio emulation at the receiving side, and the bounded delay line it feeds.

On loopback a frame arrives within microseconds; the radio layer gives it the delay
and loss the network model draws for it (``conductor.network``: the uplink table by
active uplinks and bytes, the multicast downlink), so a service run on one machine
sees the timing a locale's radio would give. It is switchable off (``enabled``
False: every frame is released on receipt).

:class:`DelayLine` holds frames until their emulated arrival, bounded in count; a
frame that would exceed it is dropped and counted, never queued without limit.
"""

from __future__ import annotations

import heapq
import math
import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from conductor.core.errors import ConfigError
from conductor.network.links import MulticastDownlink, Uplink

T = TypeVar("T")


@dataclass
class DelayLine(Generic[T]):
    """Thread-safe: ``push`` from a receiving thread, ``pop_ready`` from the cycle."""

    capacity: int = 1024
    dropped: Counter = field(default_factory=Counter)

    def __post_init__(self) -> None:
        if self.capacity < 1:
            raise ConfigError("delay line capacity must be >= 1")
        self._heap: list[tuple[float, int, T]] = []
        self._order = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, item: T, release: float) -> bool:
        if not math.isfinite(release):
            self.dropped["non_finite_release"] += 1
            return False
        with self._lock:
            if len(self._heap) >= self.capacity:
                self.dropped["backlog_full"] += 1
                return False
            heapq.heappush(self._heap, (release, self._order, item))
            self._order += 1
        return True

    def pop_ready(self, now: float) -> list[tuple[float, T]]:
        """Every (release time, item) due by ``now``, in release order."""
        out: list[tuple[float, T]] = []
        with self._lock:
            while self._heap and self._heap[0][0] <= now:
                release, _, item = heapq.heappop(self._heap)
                out.append((release, item))
        return out


@dataclass
class UplinkRadio:
    """One draw of the uplink model per received frame: its delay, or its loss."""

    rng: np.random.Generator
    uplink: Uplink = field(default_factory=Uplink)
    enabled: bool = True
    rsu_wired: bool = False

    def delay_s(self, n_active: int, size: int, is_rsu: bool) -> float | None:
        """Seconds until the frame reaches the edge; None when the radio lost it."""
        if not self.enabled or (self.rsu_wired and is_rsu):
            return 0.0
        ms = self.uplink.send(max(1, n_active), size, self.rng)
        return None if math.isnan(ms) else ms / 1e3


@dataclass
class DownlinkRadio:
    """The multicast downlink's delay and loss for one recipient."""

    rng: np.random.Generator
    downlink: MulticastDownlink = field(default_factory=MulticastDownlink)
    enabled: bool = True

    def delay_s(self, size: int, recipients: int = 1) -> float | None:
        if not self.enabled:
            return 0.0
        draw = self.downlink.draw(max(1, recipients), size, self.rng)
        return draw.delay_ms / 1e3 if draw.delivered else None
