"""The edge service's logic without sockets: intake (gate + radio) and one cycle.

:class:`EdgeCore` is what ``conductor serve`` runs, split so a test can drive it
frame by frame on a hand-made clock:

- ``intake(frame, t_recv)`` (the receiving thread): the :class:`~conductor.service.
  envelope.Gate` checks the frame before any payload byte is decoded; an accepted
  frame gets its uplink draw from the radio emulation and waits in a bounded
  :class:`~conductor.service.radio.DelayLine` until its emulated arrival.
- ``cycle(now)`` (the cycle thread, 10 Hz on the serve loop's monotonic clock): the
  frames that have arrived enter the jitter buffer (stale, duplicate and out-of-order
  ones are dropped there and counted), the buffer is drained, and one
  ``EdgePipeline.step`` runs on what it released, with the CAVs whose frames carry
  features as the fusable set (the selective uplink). A cycle without the RSU's
  message fuses its CAVs on the RSU's canvas (``AdmissionConfig.anchor_fallback``);
  one with no message at all, or no CAV to fuse, publishes nothing and changes nothing.

Membership: an agent with no accepted frame for ``drop_after_s`` is dropped (logged);
its next valid frame re-admits it. The gate's replay state is kept across a drop, so a
restarted contributor must continue its sequence numbers upward, which the
contributor's wall-clock sequence does without stored state.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from conductor.core.contracts import AgentKind
from conductor.core.errors import ConfigError, TimeOrderError
from conductor.edge.admission import NoAnchorError
from conductor.edge.jitter_buffer import JitterBuffer, JitterConfig
from conductor.edge.pipeline import EdgePipeline, StepResult
from conductor.network.aoi import AoIModel
from conductor.service.envelope import Envelope, Gate, GateConfig, Rejected, open_passed
from conductor.service.keys import Keyring
from conductor.service.radio import DelayLine, UplinkRadio


@dataclass(frozen=True)
class ServiceConfig:
    cycle_s: float = 0.1
    # The cycle of the sense tick k·cycle_s closes at k·cycle_s + cycle_offset_s: about
    # the p99 of encoder + uplink at N = 24 on the modelled radio (measured: 84 ms), so
    # the RSU's frame is rarely late (a cycle without it cannot publish).
    cycle_offset_s: float = 0.085
    # "inputs" (the default): the cycle starts as soon as the RSU's frame of the sense
    # tick and a frame of every CAV that sent features the tick before are in, and at
    # the phase at the latest, as the offline composer assumes (live AoI p95 1.17x the
    # composer's on the report recording, 1.23x with "phase", docs/benchmarks.md);
    # "phase": every cycle starts at its phase (the offset above)
    cycle_start: str = "inputs"
    radio: bool = True  # emulate the uplink's delay and loss at the edge's receiver
    drop_after_s: float = 1.0  # an agent silent this long is dropped from the locale
    pending_capacity: int = 1024  # frames waiting for their emulated arrival
    gate: GateConfig = field(default_factory=GateConfig)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cycle_s) and 0.01 <= self.cycle_s <= 10.0):
            raise ConfigError("cycle_s must lie in [0.01, 10] s")
        if not (0.0 <= self.cycle_offset_s < self.cycle_s):
            raise ConfigError("cycle_offset_s must lie in [0, cycle_s)")
        if self.cycle_start not in ("phase", "inputs"):
            raise ConfigError(f"cycle_start must be 'phase' or 'inputs', got {self.cycle_start!r}")
        if not (math.isfinite(self.drop_after_s) and self.drop_after_s > 0):
            raise ConfigError("drop_after_s must be > 0")


@dataclass(frozen=True)
class Arrived:
    envelope: Envelope
    t_recv: float  # wall clock when the socket delivered it


@dataclass(frozen=True)
class CycleOutcome:
    now: float
    result: StepResult | None
    skipped: str | None  # why nothing was published
    messages: int  # drained from the jitter buffer
    fused_bytes: int
    upstream_ms: float  # t_represent → world model serialized (NaN when skipped)
    events: tuple[tuple[str, int], ...]  # ("joined" | "dropped", agent id)


@dataclass
class EdgeCore:
    pipeline: EdgePipeline
    keyring: Keyring | None
    rng: np.random.Generator
    config: ServiceConfig = field(default_factory=ServiceConfig)
    network: AoIModel = field(default_factory=AoIModel)
    clock: Callable[[], float] | None = None  # wall clock for upstream ages (None: now)

    def __post_init__(self) -> None:
        cfg = self.config
        self.gate = Gate(self.keyring, cfg.gate)
        # with the gate in its own process: its refusals, as it last reported them, and
        # frames from it that did not parse (none unless the link is broken)
        self.remote_rejected: Counter = Counter()
        self.link_rejected: Counter = Counter()
        self._remote_received = 0
        self.remote_accepted = 0
        self.remote_by_agent: Counter = Counter()
        self.radio = UplinkRadio(self.rng, self.network.uplink, cfg.radio, self.network.rsu_wired)
        self.pending: DelayLine[Arrived] = DelayLine(cfg.pending_capacity)
        self.buffer = JitterBuffer(JitterConfig(rsu_id=self.pipeline.rsu_id))
        self.counts: Counter = Counter()
        self.bytes_in: Counter = Counter()  # accepted bytes by message type
        self._arrived: dict[tuple[int, float], Arrived] = {}
        self._last_seen: dict[int, float] = {}
        # (is RSU, age at receipt, age at emulated arrival) of recent accepted frames, ms
        self.ages: deque[tuple[bool, float, float]] = deque(maxlen=20_000)
        self._active: set[int] = set()
        # per agent, the newest sense time admitted to the jitter buffer, and that of its
        # newest frame with features (for the "inputs" cycle start)
        self._newest_in: dict[int, float] = {}
        self._features_in: dict[int, float] = {}
        # per agent: updates that fused it, and its pose-check verdicts (serve
        # --pose-check): who was refused, who got through
        self.fused_by_agent: Counter = Counter()
        self.pose_verdicts: dict[int, Counter] = {}

    # ---------------------------------------------------------------- intake
    def intake(self, frame: bytes, t_recv: float) -> str:
        """Check one frame and schedule its emulated arrival; returns "accepted",
        "radio_lost", "backlog_full" or the gate's rejection reason."""
        self.counts["received"] += 1
        try:
            env = self.gate.check(frame, t_recv)
        except Rejected as exc:
            return exc.reason
        return self._schedule(env, t_recv)

    def intake_passed(self, frame: bytes, t_recv: float) -> str:
        """One frame a gate process already passed (``service.gate_process``): its
        structure read again, its tag not; the same scheduling as ``intake``."""
        try:
            env = open_passed(frame)
        except Rejected as exc:
            self.link_rejected[exc.reason] += 1
            return exc.reason
        return self._schedule(env, t_recv)

    def gate_report(self, totals: dict) -> None:
        """A gate process's running totals: what it received and refused count as the
        edge's own (``counts["received"]``, ``rejected()``'s ``gate.*``)."""
        received = int(totals.get("received", 0))
        self.counts["received"] += max(0, received - self._remote_received)
        self._remote_received = max(self._remote_received, received)
        self.remote_rejected = Counter(
            {str(k): int(v) for k, v in dict(totals.get("rejected", {})).items()}
        )
        self.remote_accepted = int(totals.get("accepted", 0))
        self.remote_by_agent = Counter(
            {int(k): int(v) for k, v in dict(totals.get("accepted_by_agent", {})).items()}
        )

    @property
    def gate_accepted(self) -> int:
        """Frames the gate passed, inline or in its own process."""
        return self.gate.accepted + self.remote_accepted

    @property
    def accepted_by_agent(self) -> Counter:
        return self.gate.accepted_by_agent + self.remote_by_agent

    def _schedule(self, env: Envelope, t_recv: float) -> str:
        delay = self.radio.delay_s(
            max(1, len(self._active)), env.size, env.message.agent_id == self.pipeline.rsu_id
        )
        if delay is None:
            self.counts["radio_lost"] += 1
            return "radio_lost"
        if not self.pending.push(Arrived(env, t_recv), t_recv + delay):
            return "backlog_full"
        self.bytes_in[env.msg_type.name] += env.size
        self.counts["accepted"] += 1
        age = (t_recv - env.message.t_sense) * 1e3
        self.ages.append((env.message.kind == AgentKind.RSU, age, age + delay * 1e3))
        return "accepted"

    # ---------------------------------------------------------------- one cycle
    def admit(self, now: float) -> None:
        """Move the frames whose emulated arrival is due by ``now`` into the jitter
        buffer (stale, duplicate and out-of-order ones are dropped there)."""
        for release, item in self.pending.pop_ready(now):
            msg = item.envelope.message
            if self.buffer.push(msg, release, now):
                self._arrived[(msg.agent_id, msg.t_sense)] = item
                a, t = msg.agent_id, msg.t_sense
                self._newest_in[a] = max(t, self._newest_in.get(a, -math.inf))
                if item.envelope.has_features:
                    self._features_in[a] = max(t, self._features_in.get(a, -math.inf))

    def inputs_in(self, t_tick: float) -> bool:
        """Whether the cycle of sense tick ``t_tick`` has its inputs: the RSU's frame of
        that tick and one of every CAV whose frame of the tick before carried features
        (a sweep sensed in (t_tick - cycle_s, t_tick] belongs to the tick)."""
        period, eps = self.config.cycle_s, 1e-3
        floor = t_tick - period + eps
        rsu = self.pipeline.rsu_id
        if self._newest_in.get(rsu, -math.inf) < floor:
            return False
        return all(
            self._newest_in.get(a, -math.inf) >= floor
            for a, t in self._features_in.items()
            if a != rsu and floor - period <= t < floor
        )

    def cycle(self, now: float) -> CycleOutcome:
        fusable: set[int] = set()
        self.admit(now)
        try:
            messages = self.buffer.drain(now)
        except TimeOrderError:
            return CycleOutcome(now, None, "clock_backwards", 0, 0, math.nan, ())
        events = self._membership(messages, now)
        by_key: dict[tuple[int, float], Arrived] = {}
        for m in messages:
            got = self._arrived.get((m.agent_id, m.t_sense))
            if got is not None:
                by_key[(m.agent_id, m.t_sense)] = got
                if got.envelope.has_features:
                    fusable.add(m.agent_id)
        self._arrived = {k: v for k, v in self._arrived.items() if k[1] >= now - 1.0}
        for seen in (self._newest_in, self._features_in):  # bounded: recent agents only
            for a in [a for a, t in seen.items() if t < now - self.config.drop_after_s]:
                del seen[a]
        has_rsu = any(m.agent_id == self.pipeline.rsu_id for m in messages)
        if not messages:
            return CycleOutcome(now, None, "no_rsu_message", 0, 0, math.nan, events)
        try:
            result = self.pipeline.step(messages, now, fusable)
        except NoAnchorError:  # no RSU message and nothing to fuse without it
            reason = "no_valid_rsu_message" if has_rsu else "no_rsu_message"
            return CycleOutcome(now, None, reason, len(messages), 0, math.nan, events)
        except TimeOrderError:
            return CycleOutcome(now, None, "clock_backwards", len(messages), 0, math.nan, events)
        t_done = self.clock() if self.clock is not None else now + result.timings.total / 1e3
        upstream = (t_done - result.world.t_represent) * 1e3
        down, consume, drop = self.network.delivery(
            upstream, max(1, len(self._active) - 1), self.rng
        )
        estimate = upstream + down + self.network.deserialize_ms + consume + drop
        self.pipeline.controller.observe_delivery(
            estimate, result.timings.total, result.decision.age_ms
        )
        sent = {m.agent_id for m in messages}
        fused = {a for a in result.decision.selected_ids if a in sent}
        self.fused_by_agent.update(fused)
        for agent, check in self.pipeline.admission.pose_checks.items():
            self.pose_verdicts.setdefault(agent, Counter())[check.verdict.value] += 1
        fused_bytes = sum(it.envelope.size for (a, _), it in by_key.items() if a in fused)
        return CycleOutcome(now, result, None, len(messages), fused_bytes, upstream, events)

    def _membership(self, messages, now: float) -> tuple[tuple[str, int], ...]:
        events = []
        for m in messages:
            if m.agent_id not in self._active:
                self._active.add(m.agent_id)
                events.append(("joined", m.agent_id))
            self._last_seen[m.agent_id] = now
        for agent in sorted(self._active):
            if now - self._last_seen[agent] > self.config.drop_after_s:
                self._active.discard(agent)
                del self._last_seen[agent]
                events.append(("dropped", agent))
        return tuple(events)

    @property
    def active(self) -> frozenset[int]:
        return frozenset(self._active)

    def age_summary(self) -> dict:
        """Sense-to-receipt and sense-to-arrival ages of recent frames, RSU and CAVs, ms."""
        out = {}
        for name, rsu in (("rsu", True), ("cav", False)):
            rows = np.array([(a, b) for r, a, b in self.ages if r == rsu]).reshape(-1, 2)
            out[name] = {
                "received_p50_ms": _q(rows[:, 0], 50), "received_p95_ms": _q(rows[:, 0], 95),
                "arrived_p50_ms": _q(rows[:, 1], 50), "arrived_p95_ms": _q(rows[:, 1], 95),
                "arrived_p99_ms": _q(rows[:, 1], 99),
            }  # fmt: skip
        return out

    def rejected(self) -> Counter:
        """Every rejection so far by reason: the gate's, the radio's, the jitter
        buffer's and the pipeline's admission (prefixed by where it happened)."""
        out: Counter = Counter()
        out.update({f"gate.{k}": v for k, v in (self.gate.rejected + self.remote_rejected).items()})
        out.update({f"link.{k}": v for k, v in self.link_rejected.items()})
        out.update({f"pending.{k}": v for k, v in self.pending.dropped.items()})
        out.update({f"jitter.{k}": v for k, v in self.buffer.dropped.items()})
        out.update({f"admission.{k}": v for k, v in self.pipeline.rejected.items()})
        if self.pipeline.admission.unsupported_boxes:  # boxes, not messages
            out["admission.unsupported_boxes"] = self.pipeline.admission.unsupported_boxes
        return out


def _q(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else math.nan
