"""Bounded jitter buffer keyed by source timestamp (paper §3.4, DESIGN.md §4.7).

Messages enter with their arrival time; ``drain(now)`` hands the cycle every message
that has arrived, ordered by source time, never waiting for late ones. A message is
rejected and counted when its sensing time is not finite, duplicates one already
seen from the same agent, is older than the newest one already drained for that
agent or than ``max_age_s`` (stale), or lies in the future beyond a tolerance. When
full, the entry with the oldest source time is dropped first.
"""

from __future__ import annotations

import heapq
import itertools
from collections import Counter
from dataclasses import dataclass, field

from conductor.core.contracts import FeatureMessage


@dataclass(frozen=True)
class JitterConfig:
    capacity: int = 200
    max_age_s: float = 0.5
    future_tolerance_s: float = 0.05


@dataclass
class JitterBuffer:
    config: JitterConfig = field(default_factory=JitterConfig)
    dropped: Counter = field(default_factory=Counter)
    _heap: list[tuple[float, int, float, FeatureMessage]] = field(default_factory=list)
    _seen: set[tuple[int, float]] = field(default_factory=set)
    _drained_until: dict[int, float] = field(default_factory=dict)
    _order: itertools.count = field(default_factory=itertools.count)

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, message: FeatureMessage, arrival: float, now: float) -> bool:
        """Insert a message that arrived at ``arrival``; False (and counted) if rejected."""
        cfg = self.config
        t = message.t_sense
        key = (message.agent_id, t)
        if t != t or t in (float("inf"), float("-inf")):
            self.dropped["non_finite_time"] += 1
            return False
        if t > now + cfg.future_tolerance_s:
            self.dropped["future"] += 1
            return False
        if key in self._seen:
            self.dropped["duplicate"] += 1
            return False
        if t <= self._drained_until.get(message.agent_id, float("-inf")) or t < now - cfg.max_age_s:
            self.dropped["stale"] += 1
            return False
        self._seen.add(key)
        heapq.heappush(self._heap, (t, next(self._order), arrival, message))
        if len(self._heap) > cfg.capacity:
            heapq.heappop(self._heap)  # oldest source time first
            self.dropped["overflow"] += 1
        return True

    def drain(self, now: float) -> list[FeatureMessage]:
        """Every message arrived by ``now`` (source-time order), newest per agent kept."""
        ready: list[tuple[float, int, float, FeatureMessage]] = []
        waiting: list[tuple[float, int, float, FeatureMessage]] = []
        for entry in self._heap:
            (ready if entry[2] <= now else waiting).append(entry)
        stale_cut = now - self.config.max_age_s
        latest: dict[int, FeatureMessage] = {}
        for t, _, _, msg in sorted(ready):
            if t < stale_cut:
                self.dropped["stale"] += 1
                continue
            if msg.agent_id in latest:
                self.dropped["superseded"] += 1
            latest[msg.agent_id] = msg
            self._drained_until[msg.agent_id] = max(t, self._drained_until.get(msg.agent_id, t))
        self._heap = waiting
        heapq.heapify(self._heap)
        self._seen = {k for k in self._seen if k[1] >= stale_cut}
        return sorted(latest.values(), key=lambda m: (m.t_sense, m.agent_id))
