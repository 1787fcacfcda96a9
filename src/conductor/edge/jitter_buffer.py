"""Bounded jitter buffer keyed by source timestamp (paper §3.4, DESIGN.md §4.7).

Messages enter with their arrival time; ``drain(now)`` hands the cycle every agent's
newest message that has arrived, ordered by source time, never waiting for late ones.

Invariants (property-tested in ``tests/edge/test_jitter_buffer.py``):

1. **Per-agent order.** The messages released for one agent have strictly increasing
   ``t_sense`` over the buffer's life; an older message is never released after a
   newer one, whether it was waiting, late or pushed again.
2. **Bounded memory.** At most ``capacity`` messages are held, at most ``per_agent``
   of them from one agent; the ids remembered for invariant 1 are at most
   ``max_tracked_agents`` (when more are needed, the oldest are folded into one
   time floor that still rejects anything they would have rejected).
3. **Honest answers.** ``push`` returns True exactly when the message is held after
   the call; every rejection or eviction is counted in ``dropped`` under its reason.
4. **Finite time only.** A non-finite sensing or arrival time is rejected;
   ``drain`` refuses a non-finite or backwards ``now`` (TimeOrderError) and changes
   nothing.
5. **The RSU keeps its place.** Overflow evicts the oldest message of a non-RSU agent
   first, so a flood of messages from other ids cannot push the RSU's out.

Rejections: ``non_finite_time``, ``non_finite_arrival``, ``future`` (beyond
``future_tolerance_s`` ahead of ``now``), ``stale`` (older than ``max_age_s`` or not
newer than what was released for that agent), ``duplicate`` (the same agent and
``t_sense`` is already held); evictions: ``agent_quota``, ``overflow``,
``superseded`` (an older message of an agent whose newer one was released).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

from conductor.core.contracts import FeatureMessage
from conductor.core.errors import ConfigError, TimeOrderError
from conductor.sim.ids import RSU_AGENT_ID


@dataclass(frozen=True)
class JitterConfig:
    capacity: int = 200
    per_agent: int = 4
    max_age_s: float = 0.5
    future_tolerance_s: float = 0.05
    max_tracked_agents: int = 4096
    rsu_id: int = RSU_AGENT_ID

    def __post_init__(self) -> None:
        if min(self.capacity, self.per_agent, self.max_tracked_agents) < 1:
            raise ConfigError("jitter buffer sizes (capacity, per_agent, tracked) must be >= 1")
        for name in ("max_age_s", "future_tolerance_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"jitter buffer {name} must be finite and >= 0, got {value}")


@dataclass(frozen=True)
class _Entry:
    t: float
    arrival: float
    order: int
    message: FeatureMessage


@dataclass
class JitterBuffer:
    config: JitterConfig = field(default_factory=JitterConfig)
    dropped: Counter = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self._held: dict[int, list[_Entry]] = {}  # agent -> entries, oldest t first
        self._count = 0
        self._order = 0
        self._released: dict[int, float] = {}  # agent -> newest t_sense released
        self._floor = -math.inf  # newest release time of any forgotten agent
        self._clock = -math.inf  # the newest ``now`` seen

    def __len__(self) -> int:
        return self._count

    @property
    def clock(self) -> float:
        """The newest ``now`` drained at (-inf before the first drain)."""
        return self._clock

    def released_until(self, agent_id: int) -> float:
        """The newest source time released for ``agent_id`` (-inf if none remembered)."""
        return self._released.get(agent_id, self._floor)

    def push(self, message: FeatureMessage, arrival: float, now: float) -> bool:
        """Insert a message that arrived at ``arrival``; True iff it is held afterwards."""
        cfg = self.config
        t, agent = message.t_sense, message.agent_id
        if not math.isfinite(t):
            return self._reject("non_finite_time")
        if not (math.isfinite(arrival) and math.isfinite(now)):
            return self._reject("non_finite_arrival")
        now = max(now, self._clock)
        if t > now + cfg.future_tolerance_s:
            return self._reject("future")
        if t < now - cfg.max_age_s or t <= self.released_until(agent):
            return self._reject("stale")
        entries = self._held.setdefault(agent, [])
        if any(e.t == t for e in entries):
            return self._reject("duplicate")
        entry = _Entry(t, arrival, self._order, message)
        self._order += 1
        entries.append(entry)
        entries.sort(key=lambda e: (e.t, e.order))
        self._count += 1
        if len(entries) > cfg.per_agent:
            self._evict(agent, 0, "agent_quota")
        if self._count > cfg.capacity:
            self._evict(self._overflow_victim(), 0, "overflow")
        return any(e is entry for e in self._held.get(agent, ()))

    def drain(self, now: float) -> list[FeatureMessage]:
        """Every agent's newest message arrived by ``now``, in source-time order."""
        if not math.isfinite(now):
            raise TimeOrderError(f"jitter buffer drained at a non-finite time {now}")
        if now < self._clock:
            raise TimeOrderError(f"jitter buffer drained at {now}, after {self._clock}")
        self._clock = now
        stale_cut = now - self.config.max_age_s
        out: list[FeatureMessage] = []
        for agent in list(self._held):
            entries = self._held[agent]
            ready = [e for e in entries if e.arrival <= now]
            fresh = [e for e in ready if e.t >= stale_cut and e.t > self.released_until(agent)]
            self._drop("stale", len(ready) - len(fresh))
            keep = [e for e in entries if e.arrival > now]
            if fresh:
                newest = fresh[-1]
                out.append(newest.message)
                self._released[agent] = newest.t
                self._drop("superseded", len(fresh) - 1)
                waiting = len(keep)
                keep = [e for e in keep if e.t > newest.t]
                self._drop("superseded", waiting - len(keep))
            self._count -= len(entries) - len(keep)
            if keep:
                self._held[agent] = keep
            else:
                del self._held[agent]
        self._forget(stale_cut)
        return sorted(out, key=lambda m: (m.t_sense, m.agent_id))

    # ------------------------------------------------------------------ bookkeeping
    def _reject(self, reason: str) -> bool:
        self._drop(reason, 1)
        return False

    def _drop(self, reason: str, n: int) -> None:
        if n:
            self.dropped[reason] += n

    def _evict(self, agent: int, index: int, reason: str) -> None:
        entries = self._held[agent]
        del entries[index]
        if not entries:
            del self._held[agent]
        self._count -= 1
        self._drop(reason, 1)

    def _overflow_victim(self) -> int:
        """The agent holding the oldest message, a non-RSU one if there is one."""
        rsu = self.config.rsu_id
        others = [a for a in self._held if a != rsu] or list(self._held)
        return min(others, key=lambda a: (self._held[a][0].t, self._held[a][0].order))

    def _forget(self, stale_cut: float) -> None:
        """Drop release times that the age check already implies, then cap the map."""
        self._released = {a: t for a, t in self._released.items() if t >= stale_cut}
        excess = len(self._released) - self.config.max_tracked_agents
        if excess > 0:
            oldest = sorted(self._released.items(), key=lambda kv: kv[1])[:excess]
            for agent, t in oldest:
                del self._released[agent]
                self._floor = max(self._floor, t)
