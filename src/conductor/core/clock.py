"""Clocks. The core never reads the wall clock except through one of these."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """Source of time in seconds. ``now`` is monotonic within one run."""

    def now(self) -> float: ...


class WallClock:
    """The machine's monotonic high-resolution clock (for latency measurement)."""

    def now(self) -> float:
        return time.perf_counter()


class FakeClock:
    """A clock that only moves when told to; for tests and replay."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)

    def now(self) -> float:
        return self._t

    def advance(self, dt: float) -> None:
        if dt < 0:
            raise ValueError(f"cannot move a clock backwards (dt={dt})")
        self._t += float(dt)
