"""One contributor message's trip to the edge: sent after its encoder, one uplink draw.

A :class:`Trip` is the single source of a message's timing: the replay engine pushes
it into the jitter buffer at :attr:`Trip.arrival` (or drops it when the uplink lost
it), and the AoI of an update that fused it is composed from the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from conductor.core.contracts import FeatureMessage


@dataclass(frozen=True)
class Trip:
    """backbone_ms: encoder time on the contributor; uplink_ms: the radio delay (NaN if
    the packet was lost)."""

    message: FeatureMessage
    backbone_ms: float
    uplink_ms: float

    @property
    def arrived(self) -> bool:
        return math.isfinite(self.uplink_ms)

    @property
    def age_ms(self) -> float:
        """Age of the message when it reaches the edge (NaN if lost)."""
        return self.backbone_ms + self.uplink_ms

    @property
    def arrival(self) -> float:
        """Edge arrival time, seconds on the sensing clock (NaN if lost)."""
        return self.message.t_sense + self.age_ms / 1e3
