"""``conductor contribute``: one RSU or CAV uplinking to the edge at 10 Hz.

On a shared epoch, scene frame k is sensed at wall time ``epoch + k / frame_rate``; the
contributor's :class:`MessageSource` makes that frame's message and the contributor
sends it over a PUSH socket, signed with its key (``envelope.seal``). Two sources:
:class:`ReplaySource` replays the agent's messages of a recorded locale (encoded once,
``replay``; the recording loops when ``loop``) after the encoder's time as the network
model's backbone draw; ``sim_source.SimSource`` runs the simulator for the agent's own
sensor and encodes each sweep with the shipped weights, so the encoder's time is real.
A source whose compute runs past the next sweep skips the sweeps it had no time for
(counted ``skipped_compute``).

Selective uplink: the contributor subscribes to the world model (CONFLATE: only the
latest matters) and sends its full feature message when the newest world model asks
for it (``next_selected_ids``), else only its PSM + pose. It fails open: with no world
model in the last ``selection_timeout_s`` (start-up, an edge restart, a lost
downlink) it sends features. The RSU always sends features.

Sequence numbers are the contributor's wall clock in microseconds (strictly
increasing), so a restarted contributor continues above what the edge saw before.

Fault injection for the service's tests and benchmarks (all off by default):
``clock_offset_s`` (its clock runs ahead), ``rate_multiplier`` (each tick sent that
many times, fresh sequence numbers: a flood), ``duplicate`` (probability of sending
the same frame twice: a replay), ``reorder`` (probability of holding a frame back
and sending it after the next one), ``pose_offset_m`` (every frame claims a pose
shifted by this many metres along the locale's x axis: pose forgery by a key holder).
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.errors import ConfigError
from conductor.network.delay_table import lognormal_from_mean_p95
from conductor.service.envelope import MsgType, seal
from conductor.service.keys import AgentKey
from conductor.service.ops import (
    DEFAULT_DOWNLINK,
    DEFAULT_UPLINK,
    JsonLog,
    StopFlag,
    client_socket,
    percentiles,
)
from conductor.service.replay import AgentReplay, StoreMeta


@dataclass(frozen=True)
class ContributorConfig:
    uplink: str = DEFAULT_UPLINK
    downlink: str = DEFAULT_DOWNLINK
    epoch: float = 0.0  # wall time of scene frame 0 (0: the current tick)
    loop: bool = True
    selective: bool = True
    selection_timeout_s: float = 0.5
    # keep sending features this long after a world model last asked (0: only while
    # the newest asks); covers the selector's choice flickering across the uplink's lag
    feature_hold_s: float = 0.0
    backbone_mean_ms: float = 15.0
    backbone_p95_ms: float = 20.0
    sndhwm: int = 8
    clock_offset_s: float = 0.0
    rate_multiplier: int = 1
    duplicate: float = 0.0
    reorder: float = 0.0
    seed: int = 0
    curve: Path | None = None  # folder with edge.curve.pub: encrypted links (CurveZMQ)
    pose_offset_m: float = 0.0

    def __post_init__(self) -> None:
        if not (1 <= self.rate_multiplier <= 100):
            raise ConfigError("rate_multiplier must lie in [1, 100]")
        for name in ("duplicate", "reorder"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} is a probability in [0, 1]")
        if not (math.isfinite(self.feature_hold_s) and 0.0 <= self.feature_hold_s <= 10.0):
            raise ConfigError("feature_hold_s must lie in [0, 10] s")
        if not math.isfinite(self.clock_offset_s):
            raise ConfigError("clock_offset_s must be finite")
        if not (math.isfinite(self.pose_offset_m) and abs(self.pose_offset_m) <= 1000.0):
            raise ConfigError("pose_offset_m must be finite, within ±1000 m")


@dataclass
class Sequencer:
    """Strictly increasing, wall-clock microseconds: survives a restart without state
    (a burst runs ahead of the clock by one µs per number, far below a restart's time)."""

    last: int = 0

    def next(self) -> int:
        self.last = max(self.last + 1, time.time_ns() // 1000)
        return self.last


@dataclass
class Selection:
    """The world models' word on this agent (selective uplink): it sends features
    when a world model heard in the last ``hold_s`` named it (0: the newest one), or
    when it has heard none for ``timeout_s`` (fail open)."""

    agent_id: int
    timeout_s: float
    hold_s: float = 0.0
    asked: bool = False
    t_heard: float = -math.inf
    t_asked: float = -math.inf  # when a world model last named this agent
    heard: int = 0
    unreadable: int = 0

    def observe(self, payload: bytes, t: float) -> None:
        from conductor.edge.wire import WireError, read_header

        try:
            header = read_header(payload)
        except WireError:
            self.unreadable += 1
            return
        self.asked = self.agent_id in set(header.next_selected_ids.tolist())
        if self.asked:
            self.t_asked = t
        self.t_heard = t
        self.heard += 1

    def wants_features(self, t: float) -> bool:
        held = self.hold_s > 0 and t - self.t_asked <= self.hold_s
        return self.asked or held or t - self.t_heard > self.timeout_s


class Ready(Protocol):
    """A sensed frame, encoded: its message with features or PSM + pose only."""

    def message(self, features: bool) -> FeatureMessage: ...


class MessageSource(Protocol):
    """Where a contributor's messages come from. Tick k is scene frame k, sensed at
    wall time ``t_sense``; the message's ``t_sense`` is set by the contributor."""

    agent_id: int
    kind: AgentKind
    frame_rate: float

    def present(self, k: int) -> bool | None:
        """Whether the agent is in the locale at tick k (None: no frames left)."""
        ...

    def produce(self, k: int, t_sense: float, stop: StopFlag) -> Ready | None:
        """Tick k's message once its compute is done (called at ``t_sense``; None:
        stopped while waiting)."""
        ...


@dataclass(frozen=True)
class _Stored:
    replay: AgentReplay
    row: int
    t_sense: float  # on the wall clock

    def message(self, features: bool) -> FeatureMessage:
        m = self.replay.message(self.row, features)
        return FeatureMessage(m.agent_id, m.kind, self.t_sense, m.pose, m.payload)


@dataclass
class ReplaySource:
    """An agent's messages of a recorded locale (encoded once), sent after the
    encoder's time drawn from the network model's backbone distribution."""

    replay: AgentReplay
    meta: StoreMeta
    rng: np.random.Generator
    loop: bool = True
    backbone_mean_ms: float = 15.0
    backbone_p95_ms: float = 20.0

    def __post_init__(self) -> None:
        self.agent_id = self.replay.agent_id
        self.kind = self.replay.kind
        self.frame_rate = self.meta.frame_rate
        self._row: int | None = None

    def present(self, k: int) -> bool | None:
        if not self.loop and k >= self.meta.frames:
            return None
        self._row = self.replay.at(k % self.meta.frames)
        return self._row is not None

    def produce(self, k: int, t_sense: float, stop: StopFlag) -> Ready | None:
        if self._row is None:
            raise RuntimeError("produce() before present() found the agent")
        backbone = float(
            lognormal_from_mean_p95(self.backbone_mean_ms, self.backbone_p95_ms, self.rng)
        )
        if stop.wait(t_sense + backbone / 1e3 - time.time()):
            return None
        # an unsynchronised sweep is older than its frame by its phase
        frame = int(self.replay.frames[self._row])
        lag = float(self.replay.t[self._row]) - (self.meta.t0 + frame / self.frame_rate)
        return _Stored(self.replay, self._row, t_sense + lag)


@dataclass
class Contributor:
    source: MessageSource
    key: AgentKey | None
    config: ContributorConfig = field(default_factory=ContributorConfig)
    log: JsonLog = field(default_factory=lambda: JsonLog("contributor"))

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng([self.config.seed, self.source.agent_id])
        self.sent: Counter = Counter()
        self.bytes: Counter = Counter()
        self.compute_ms: deque[float] = deque(maxlen=10_000)  # sweep time -> ready
        self.skipped_compute = 0  # sweeps skipped: the compute ran past them
        self.sequencer = Sequencer()
        cfg = self.config
        self.selection = Selection(
            self.source.agent_id, cfg.selection_timeout_s, cfg.feature_hold_s
        )

    @classmethod
    def replaying(
        cls,
        replay: AgentReplay,
        meta: StoreMeta,
        key: AgentKey | None,
        config: ContributorConfig | None = None,
        log: JsonLog | None = None,
    ) -> Contributor:
        """A contributor replaying ``replay`` (the backbone draws from ``config``)."""
        cfg = config or ContributorConfig()
        rng = np.random.default_rng([cfg.seed, replay.agent_id, 1])
        source = ReplaySource(
            replay, meta, rng, cfg.loop, cfg.backbone_mean_ms, cfg.backbone_p95_ms
        )
        return cls(source, key, cfg, log or JsonLog("contributor"))

    def run(self, stop: StopFlag) -> dict:
        import zmq

        cfg, source = self.config, self.source
        push = client_socket(zmq.PUSH, cfg.uplink, cfg.curve, SNDHWM=cfg.sndhwm)
        sub = None
        is_rsu = source.kind == AgentKind.RSU
        if cfg.selective and not is_rsu:
            sub = client_socket(zmq.SUB, cfg.downlink, cfg.curve, CONFLATE=1)
        rate = source.frame_rate
        period = 1.0 / rate
        epoch = cfg.epoch or math.floor(time.time() * rate) / rate
        k = max(0, math.ceil((time.time() - epoch) / period))
        held: bytes | None = None
        self.log("start", agent=source.agent_id, epoch=epoch, first_tick=k)
        try:
            while not stop:
                present = source.present(k)
                if present is None:  # the recording ended (no loop)
                    break
                t_sense = epoch + k * period
                if not present:  # not in the locale at this frame
                    k += 1
                    stop.wait(t_sense + period - time.time())
                    continue
                if stop.wait(t_sense - time.time()):
                    break
                ready = source.produce(k, t_sense, stop)
                if ready is None:
                    break
                self.compute_ms.append((time.time() - t_sense) * 1e3)
                if sub is not None:
                    while sub.poll(0):
                        self.selection.observe(sub.recv(), time.time())
                features = is_rsu or sub is None or self.selection.wants_features(time.time())
                frames = self._frames(ready.message(features), features)
                for data in frames:
                    if cfg.reorder and held is None and self.rng.uniform() < cfg.reorder:
                        held = data
                        continue
                    self._send(push, data, features)
                    if held is not None:
                        self._send(push, held, features, "reordered")
                        held = None
                    if cfg.duplicate and self.rng.uniform() < cfg.duplicate:
                        self._send(push, data, features, "duplicate")
                # a compute that ran past the next sweep skips the sweeps it missed
                k_next = max(k + 1, math.ceil((time.time() - epoch) / period))
                self.skipped_compute += k_next - k - 1
                k = k_next
        finally:
            push.close(linger=200)  # what is queued still goes out on a graceful stop
            if sub is not None:
                sub.close(0)
        summary = {
            "agent": source.agent_id,
            "sent": dict(self.sent),
            "bytes": dict(self.bytes),
            "compute_ms": percentiles(self.compute_ms),
            "skipped_compute": self.skipped_compute,
            "world_models_heard": self.selection.heard,
            "stopped_by": stop.signal or "time",
        }
        self.log("summary", agent=source.agent_id, sent=summary["sent"])
        return summary

    def _frames(self, base: FeatureMessage, features: bool) -> list[bytes]:
        cfg = self.config
        out = []
        pose = base.pose
        if cfg.pose_offset_m:
            pose = pose.copy()
            pose[0, 3] += cfg.pose_offset_m
        for i in range(cfg.rate_multiplier):
            # a flood sends distinct messages, 1 ms apart in sense time
            t = base.t_sense + cfg.clock_offset_s + i * 1e-3
            msg = type(base)(base.agent_id, base.kind, t, pose, base.payload)
            mtype = MsgType.FEATURES if features else MsgType.PSM_ONLY
            out.append(seal(self.key, msg, self.sequencer.next(), mtype))
        return out

    def _send(self, push, data: bytes, features: bool, what: str = "") -> None:
        import zmq

        try:
            push.send(data, zmq.NOBLOCK)
        except zmq.Again:
            self.sent["dropped_hwm"] += 1
            return
        kind = "features" if features else "psm_only"
        self.sent[kind if not what else what] += 1
        self.bytes[kind] += len(data)
