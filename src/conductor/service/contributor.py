"""``conductor contribute``: one RSU or CAV uplinking to the edge at 10 Hz.

The contributor replays its own messages of a recorded locale (``replay``), on a
shared epoch: scene frame k is sensed at wall time ``epoch + k / frame_rate`` (the
recording loops when ``loop``), sent after the encoder's time (the network model's
backbone draw) over a PUSH socket, signed with its key (``envelope.seal``).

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
and sending it after the next one).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from conductor.core.contracts import AgentKind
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
    backbone_mean_ms: float = 15.0
    backbone_p95_ms: float = 20.0
    sndhwm: int = 8
    clock_offset_s: float = 0.0
    rate_multiplier: int = 1
    duplicate: float = 0.0
    reorder: float = 0.0
    seed: int = 0
    curve: Path | None = None  # folder with edge.curve.pub: encrypted links (CurveZMQ)

    def __post_init__(self) -> None:
        if not (1 <= self.rate_multiplier <= 100):
            raise ConfigError("rate_multiplier must lie in [1, 100]")
        for name in ("duplicate", "reorder"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} is a probability in [0, 1]")
        if not math.isfinite(self.clock_offset_s):
            raise ConfigError("clock_offset_s must be finite")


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
    """The newest world model's word on this agent (selective uplink)."""

    agent_id: int
    timeout_s: float
    asked: bool = False
    t_heard: float = -math.inf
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
        self.t_heard = t
        self.heard += 1

    def wants_features(self, t: float) -> bool:
        return self.asked or t - self.t_heard > self.timeout_s


@dataclass
class Contributor:
    replay: AgentReplay
    meta: StoreMeta
    key: AgentKey | None
    config: ContributorConfig = field(default_factory=ContributorConfig)
    log: JsonLog = field(default_factory=lambda: JsonLog("contributor"))

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng([self.config.seed, self.replay.agent_id])
        self.sent: Counter = Counter()
        self.bytes: Counter = Counter()
        self.sequencer = Sequencer()
        self.selection = Selection(self.replay.agent_id, self.config.selection_timeout_s)

    def run(self, stop: StopFlag) -> dict:
        import zmq

        cfg = self.config
        push = client_socket(zmq.PUSH, cfg.uplink, cfg.curve, SNDHWM=cfg.sndhwm)
        sub = None
        is_rsu = self.replay.kind == AgentKind.RSU
        if cfg.selective and not is_rsu:
            sub = client_socket(zmq.SUB, cfg.downlink, cfg.curve, CONFLATE=1)
        period = 1.0 / self.meta.frame_rate
        epoch = cfg.epoch or math.floor(time.time() * self.meta.frame_rate) / self.meta.frame_rate
        k = max(0, math.ceil((time.time() - epoch) / period))
        held: bytes | None = None
        self.log("start", agent=self.replay.agent_id, epoch=epoch, first_tick=k)
        try:
            while not stop:
                frame = k % self.meta.frames if cfg.loop else k
                if not cfg.loop and frame >= self.meta.frames:
                    break
                t_sense = epoch + k * period
                k += 1
                row = self.replay.at(frame)
                if row is None:  # not in the locale at this frame
                    stop.wait(t_sense + period - time.time())
                    continue
                backbone = float(
                    lognormal_from_mean_p95(cfg.backbone_mean_ms, cfg.backbone_p95_ms, self.rng)
                )
                if stop.wait(t_sense + backbone / 1e3 - time.time()):
                    break
                if sub is not None:
                    while sub.poll(0):
                        self.selection.observe(sub.recv(), time.time())
                features = is_rsu or sub is None or self.selection.wants_features(time.time())
                frames = self._frames(row, t_sense, features)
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
        finally:
            push.close(0)
            if sub is not None:
                sub.close(0)
        summary = {
            "agent": self.replay.agent_id,
            "sent": dict(self.sent),
            "bytes": dict(self.bytes),
            "world_models_heard": self.selection.heard,
            "stopped_by": stop.signal or "time",
        }
        self.log("summary", agent=self.replay.agent_id, sent=summary["sent"])
        return summary

    def _frames(self, row: int, t_sense: float, features: bool) -> list[bytes]:
        cfg = self.config
        base = self.replay.message(row, features)
        out = []
        for i in range(cfg.rate_multiplier):
            # a flood sends distinct messages, 1 ms apart in sense time
            t = t_sense + cfg.clock_offset_s + i * 1e-3
            msg = type(base)(base.agent_id, base.kind, t, base.pose, base.payload)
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
