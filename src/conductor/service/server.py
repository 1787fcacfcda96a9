"""``conductor serve``: the edge as a process.

Two threads around one :class:`~conductor.service.edge_core.EdgeCore`:

- the receiver drains the PULL socket (many contributors to one edge; RCVHWM bounds
  what waits in the socket, MAXMSGSIZE drops absurd frames in libzmq itself) and hands
  each frame to ``EdgeCore.intake`` (gate, radio, bounded delay line);
- the cycle loop ticks at ``cycle_s`` on the monotonic clock, phase-locked to the
  sense grid (tick k at wall time k·cycle_s + cycle_offset_s, measured once against
  the monotonic clock, so a wall-clock jump cannot stall or double a cycle). It runs
  ``EdgeCore.cycle`` and publishes the world model with one non-blocking PUB send:
  one send reaches every subscriber (the multicast property), and SNDHWM drops for a
  subscriber that stops reading instead of stalling the edge. A cycle that overruns
  its period skips the ticks it missed (counted) instead of queueing them. A cycle
  that has no new world model (no RSU message and no CAV features to fuse without it)
  re-sends the latest one, byte for byte, under the sequence number it was first
  published with (``repeat_latest``, counted as ``repeated``): every cycle carries a
  world model, so a recipient hears the edge at 10 Hz whatever its inputs did, and one
  that lost the latest on the downlink gets a second copy. A repeat is never new information: its
  AoI at the recipient is the latest model's, a cycle older.

Metrics (``prometheus_client``, opt-in ``metrics_port``, bound to 127.0.0.1): stage
times, K*_cav, the edge's AoI estimate, cycle time, rejects by reason, queue depths,
publishes, active contributors. Logs: one JSON object per line on stderr. SIGINT or
SIGTERM stops both threads after the current cycle and prints a final summary.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from conductor.core.errors import ConfigError
from conductor.service.edge_core import EdgeCore
from conductor.service.gate_process import (
    STAMP,
    GateProcess,
    GateProcessConfig,
    drain,
    private_link,
)
from conductor.service.ops import (
    DEFAULT_DOWNLINK,
    DEFAULT_UPLINK,
    JsonLog,
    StopFlag,
    percentiles,
)

HISTORY = 200_000  # per-update records kept (5.5 h at 10 Hz)
STAGES = ("filter", "decode", "fuse", "detect", "track", "predict", "serialize")
NO_STAGES = (math.nan,) * len(STAGES)
POLL_S = 0.002  # cycle_start "inputs": how often the cycle looks for its inputs


@dataclass(frozen=True)
class ServeConfig:
    uplink: str = DEFAULT_UPLINK
    downlink: str = DEFAULT_DOWNLINK
    metrics_port: int | None = None
    rcvhwm: int = 1000
    sndhwm: int = 4
    max_cycles: int | None = None
    ready_file: Path | None = None  # touched once the sockets are bound
    cycle_log: Path | None = None  # one CSV row per tick: published, skipped or missed
    curve: Path | None = None  # folder with edge.curve: encrypt both links (CurveZMQ)
    # "inline": the receiving thread runs the gate; "process": a child process binds the
    # uplink and hands over only what it passed (service.gate_process)
    gate: str = "inline"
    keys: Path | None = None  # the key folder, for a gate process
    # a cycle without a new world model re-sends the latest (module docstring)
    repeat_latest: bool = True

    def __post_init__(self) -> None:
        if self.gate not in ("inline", "process"):
            raise ConfigError(f"gate must be inline or process, not {self.gate!r}")


class Metrics:
    """The Prometheus series of one edge (its own registry)."""

    def __init__(self, port: int | None) -> None:
        from prometheus_client import CollectorRegistry, Gauge, Histogram
        from prometheus_client import Counter as Total

        self.registry = CollectorRegistry()
        r = self.registry
        self.stage = Gauge("conductor_stage_ms", "last update's stage time", ["stage"], registry=r)
        self.cycle = Histogram(
            "conductor_cycle_ms", "edge compute per update", registry=r,
            buckets=(10, 25, 50, 75, 100, 130, 160, 200, 300, 500, 1000),
        )  # fmt: skip
        self.aoi = Histogram(
            "conductor_aoi_estimate_ms", "edge-side AoI estimate per update", registry=r,
            buckets=(50, 100, 150, 200, 250, 300, 400, 600, 1000),
        )  # fmt: skip
        self.k_cav = Gauge("conductor_k_cav", "CAVs fused in the last update", registry=r)
        self.tracks = Gauge("conductor_tracks", "tracks in the last world model", registry=r)
        self.active = Gauge("conductor_active_contributors", "agents heard recently", registry=r)
        self.queue = Gauge("conductor_queue_depth", "frames waiting", ["queue"], registry=r)
        self.rejects = Total(
            "conductor_rejected", "frames and messages refused", ["reason"], registry=r
        )
        self.published = Total("conductor_published", "world models published", registry=r)
        self.repeated = Total(
            "conductor_repeated", "cycles that re-sent the latest world model", registry=r
        )
        self.skipped = Total(
            "conductor_skipped", "cycles without a publish", ["reason"], registry=r
        )
        self.received = Total("conductor_received", "frames received", registry=r)
        self._seen: Counter = Counter()
        self.port = None
        if port is not None:
            from prometheus_client import start_http_server

            server, _thread = start_http_server(port, addr="127.0.0.1", registry=r)
            self.port = server.server_port
            self._server = server

    def rejected(self, totals: Counter) -> None:
        for reason, n in totals.items():
            if n > self._seen[reason]:
                self.rejects.labels(reason).inc(n - self._seen[reason])
                self._seen[reason] = n

    def close(self) -> None:
        if getattr(self, "_server", None) is not None:
            self._server.shutdown()


@dataclass
class EdgeServer:
    core: EdgeCore
    config: ServeConfig = field(default_factory=ServeConfig)
    log: JsonLog = field(default_factory=lambda: JsonLog("edge"))

    def __post_init__(self) -> None:
        # per-update records for the summary: the newest HISTORY (days of 10 Hz stay bounded)
        self.cycle_ms: deque[float] = deque(maxlen=HISTORY)
        self.aoi_estimate_ms: deque[float] = deque(maxlen=HISTORY)
        self.k_cav: deque[int] = deque(maxlen=HISTORY)
        self.skipped: Counter = Counter()
        self.missed_ticks = 0
        self.early_starts = 0  # cycles started before their phase (cycle_start "inputs")
        self.published = 0
        self.publish_failed = 0
        self.repeated = 0  # cycles that re-sent the latest world model (repeat_latest)
        self._latest: bytes | None = None
        self.fused_bytes: deque[int] = deque(maxlen=HISTORY)
        self.rss_mb: deque[float] = deque(maxlen=HISTORY)
        self._errors = 0
        self.ticks: deque[tuple] = deque(maxlen=HISTORY)

    # ---------------------------------------------------------------- threads
    def _receive(self, pull, stop: StopFlag, metrics: Metrics) -> None:
        """Drain the socket in batches: every frame already queued when the first one
        is received is stamped with that instant before any is checked, so the receive
        time of the last of 24 simultaneous frames does not include the gate's work on
        the other 23 (nor the GIL's turns with the cycle thread)."""
        import zmq

        while not stop:
            try:
                try:
                    # a blocking receive (RCVTIMEO) waits in libzmq without the GIL; a
                    # poll loop would spin on wake-ups without a message (as when
                    # peers die) and starve the cycle thread
                    first = pull.recv(copy=True)
                except zmq.Again:
                    continue
                t_recv = time.time()
                batch = drain(pull, first)
                for frame in batch:
                    self.core.intake(frame, t_recv)
                metrics.received.inc(len(batch))
            except zmq.ZMQError as exc:  # a closing context, or an OS error
                if stop:
                    break
                self._errors += 1
                self.log("receive_error", warn=True, error=str(exc))
                time.sleep(0.01)

    def _receive_passed(self, link, stop: StopFlag, metrics: Metrics) -> None:
        """The private link from a gate process: passed frames and its counters."""
        import zmq

        while not stop:
            try:
                try:
                    parts = link.recv_multipart(copy=True)
                except zmq.Again:
                    continue
                self._on_link(parts, metrics)
            except (zmq.ZMQError, ValueError) as exc:
                if stop:
                    break
                self._errors += 1
                self.log("receive_error", warn=True, error=str(exc))
                time.sleep(0.01)

    def _on_link(self, parts: list, metrics: Metrics, frames: bool = True) -> None:
        kind = parts[0] if parts else b""
        if kind == b"F" and len(parts) == 3 and len(parts[1]) == STAMP.size:
            if frames:
                self.core.intake_passed(parts[2], STAMP.unpack(parts[1])[0])
        elif kind == b"C" and len(parts) == 2:
            before = self.core.counts["received"]
            self.core.gate_report(json.loads(parts[1]))
            metrics.received.inc(self.core.counts["received"] - before)
        else:
            self.core.link_rejected["malformed"] += 1

    def _drain_link(self, link, metrics: Metrics) -> None:
        """After the gate process stopped: its last counters (frames no cycle will use)."""
        import zmq

        deadline = time.monotonic() + 1.0
        quiet_since = None
        while time.monotonic() < deadline:
            try:
                self._on_link(link.recv_multipart(zmq.NOBLOCK), metrics, frames=False)
                quiet_since = None
            except zmq.Again:
                quiet_since = quiet_since or time.monotonic()
                if time.monotonic() - quiet_since > 0.2:  # nothing more in flight
                    break
                time.sleep(0.01)

    def run(self, stop: StopFlag) -> dict:
        import zmq

        cfg = self.config
        core = self.core
        period = core.config.cycle_s
        offset = core.config.cycle_offset_s
        metrics = Metrics(cfg.metrics_port)
        ctx: zmq.Context = zmq.Context.instance()
        pull = ctx.socket(zmq.PULL)
        pull.setsockopt(zmq.RCVHWM, cfg.rcvhwm)
        pull.setsockopt(zmq.MAXMSGSIZE, 4 * core.config.gate.max_frame_bytes)
        pull.setsockopt(zmq.LINGER, 0)
        pull.setsockopt(zmq.RCVTIMEO, 50)  # the receiver looks at the stop flag this often
        pub = ctx.socket(zmq.PUB)
        pub.setsockopt(zmq.SNDHWM, cfg.sndhwm)
        pub.setsockopt(zmq.LINGER, 0)
        if cfg.curve is not None:
            from conductor.service.curve import secure_server

            secure_server(pull, cfg.curve)
            secure_server(pub, cfg.curve)
        gate_proc = None
        if cfg.gate == "process":  # the edge binds its private end, the child the uplink
            link, link_dir = private_link()
            pull.bind(link)
            gate_proc = GateProcess(
                GateProcessConfig(cfg.uplink, link, cfg.keys, core.config.gate, cfg.rcvhwm,
                                  cfg.curve)
            )  # fmt: skip
            gate_proc.start()
            pull.setsockopt(zmq.MAXMSGSIZE, 8 * core.config.gate.max_frame_bytes)
        else:
            pull.bind(cfg.uplink)
        pub.bind(cfg.downlink)
        if cfg.ready_file is not None:
            cfg.ready_file.parent.mkdir(parents=True, exist_ok=True)
            cfg.ready_file.touch()
        sys.setswitchinterval(0.001)  # the receiver gets the GIL within 1 ms, not 5
        target = self._receive if gate_proc is None else self._receive_passed
        receiver = threading.Thread(target=target, args=(pull, stop, metrics), daemon=True)
        receiver.start()
        wall0, mono0 = time.time(), time.monotonic()
        first = (math.floor((wall0 - offset) / period) + 1) * period + offset
        k = 0
        self.log(
            "start", uplink=cfg.uplink, downlink=cfg.downlink, metrics_port=metrics.port,
            cycle_s=period, cycle_offset_s=offset, radio=core.config.radio,
            policy=core.pipeline.policy.name, keys=len(core.keyring) if core.keyring else 0,
        )  # fmt: skip
        started = time.monotonic()
        early = core.config.cycle_start == "inputs"
        try:
            while not stop and (cfg.max_cycles is None or k < cfg.max_cycles):
                tick_mono = mono0 + (first - wall0) + k * period
                if early:  # from the sense tick on, start once the inputs are in
                    tick_mono = self._inputs_or(tick_mono, tick_mono - offset, wall0, mono0, stop)
                if stop.wait(tick_mono - time.monotonic()):
                    break
                now = wall0 + (tick_mono - mono0)  # the tick's wall time, from the monotonic clock
                self._one_cycle(now, pub, metrics)
                k += 1
                behind = time.monotonic() - (mono0 + (first - wall0) + k * period)
                if behind > 0:  # overran: skip the ticks already missed
                    skip = int(behind // period) + 1 if behind >= period else 0
                    for j in range(skip):
                        self.ticks.append(
                            (now + (j + 1) * period, "missed", math.nan, 0, math.nan, 0, *NO_STAGES)
                        )
                    self.missed_ticks += skip
                    k += skip
        finally:
            stop.set()
            receiver.join(timeout=2.0)
            if gate_proc is not None:
                gate_proc.stop()
                self._drain_link(pull, metrics)
                shutil.rmtree(link_dir, ignore_errors=True)
            pull.close(0)
            pub.close(0)
            metrics.close()
        summary = self.summary(time.monotonic() - started, stop.signal or "time")
        self.log("summary", **summary)
        if cfg.cycle_log is not None:
            self.write_cycle_log(cfg.cycle_log)
        return summary

    def _inputs_or(
        self, deadline: float, sense_mono: float, wall0: float, mono0: float, stop: StopFlag
    ) -> float:
        """The monotonic time to start the cycle of the sense tick at ``sense_mono``:
        when ``EdgeCore.inputs_in`` first holds (polled every ``POLL_S``), else
        ``deadline`` (the phase)."""
        core = self.core
        t_tick = wall0 + (sense_mono - mono0)
        if stop.wait(sense_mono - time.monotonic()):
            return deadline
        while (t := time.monotonic()) < deadline and not stop:
            core.admit(wall0 + (t - mono0))
            if core.inputs_in(t_tick):
                self.early_starts += 1
                return t
            stop.wait(min(POLL_S, deadline - t))
        return deadline

    def write_cycle_log(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w") as fh:
            fh.write("t,outcome,compute_ms,k_cav,upstream_ms,messages," + ",".join(STAGES) + "\n")
            for row in self.ticks:
                fh.write(",".join(f"{v:.6f}" if isinstance(v, float) else str(v) for v in row))
                fh.write("\n")

    def _one_cycle(self, now: float, pub, metrics: Metrics) -> None:
        import zmq

        core = self.core
        t0 = time.monotonic()
        out = core.cycle(now)
        for event, agent in out.events:
            self.log(f"contributor_{event}", agent=agent)
        if out.result is None:
            self.skipped[out.skipped or "unknown"] += 1
            metrics.skipped.labels(out.skipped or "unknown").inc()
            why = out.skipped or "unknown"
            if self.config.repeat_latest and self._latest is not None:
                try:
                    pub.send(self._latest, zmq.NOBLOCK)
                    self.repeated += 1
                    metrics.repeated.inc()
                    why += "+repeated"
                except zmq.ZMQError:
                    self.publish_failed += 1
            self.ticks.append(
                (now, why, (time.monotonic() - t0) * 1e3, 0, math.nan, out.messages, *NO_STAGES)
            )
        else:
            res = out.result
            self._latest = res.payload
            try:
                pub.send(res.payload, zmq.NOBLOCK)
                self.published += 1
                metrics.published.inc()
            except zmq.ZMQError:
                self.publish_failed += 1
            compute = (time.monotonic() - t0) * 1e3
            self.cycle_ms.append(compute)
            self.k_cav.append(res.decision.k_cav)
            self.aoi_estimate_ms.append(out.upstream_ms)
            self.fused_bytes.append(out.fused_bytes)
            stages = tuple(float(getattr(res.timings, st)) for st in STAGES)
            self.ticks.append(
                (now, "published", compute, res.decision.k_cav, out.upstream_ms, out.messages,
                 *stages)
            )  # fmt: skip
            metrics.cycle.observe(compute)
            metrics.aoi.observe(out.upstream_ms)
            metrics.k_cav.set(res.decision.k_cav)
            metrics.tracks.set(len(res.world.tracks))
            for stage in STAGES:
                metrics.stage.labels(stage).set(getattr(res.timings, stage))
        metrics.active.set(len(core.active))
        metrics.queue.labels("pending").set(len(core.pending))
        metrics.queue.labels("jitter").set(len(core.buffer))
        metrics.rejected(core.rejected())
        if len(self.cycle_ms) % 50 == 1:
            self.rss_mb.append(_rss_mb())

    def summary(self, seconds: float, stopped_by: str) -> dict:
        core = self.core
        rss = self.rss_mb or [math.nan]
        return {
            "seconds": seconds,
            "published": self.published,
            "repeated": self.repeated,
            "publish_failed": self.publish_failed,
            "skipped": dict(self.skipped),
            "published_without_rsu": core.pipeline.admission.anchor_absent_cycles,
            "missed_ticks": self.missed_ticks,
            "early_starts": self.early_starts,
            "cycle_ms": percentiles(self.cycle_ms),
            "upstream_ms": percentiles(self.aoi_estimate_ms),
            "k_cav_mean": float(np.mean(self.k_cav)) if self.k_cav else math.nan,
            "counts": dict(core.counts) | {"gate_accepted": core.gate_accepted},
            "accepted_by_agent": {str(a): n for a, n in core.accepted_by_agent.items()},
            "rejected": dict(core.rejected()),
            "fused_by_agent": {str(a): n for a, n in sorted(core.fused_by_agent.items())},
            "pose_checks_by_agent": {
                str(a): dict(v) for a, v in sorted(core.pose_verdicts.items())
            },
            "bytes_in": dict(core.bytes_in),
            "fused_bytes_per_update": _mean(self.fused_bytes),
            "active_contributors": len(core.active),
            "frame_ages": core.age_summary(),
            "rss_mb": {"first": rss[0], "max": max(rss), "last": rss[-1]},
            "receive_errors": self._errors,
            "stopped_by": stopped_by,
        }


def _mean(values) -> float:
    return float(np.mean(values)) if values else math.nan


def _rss_mb() -> float:
    """Resident set size of this process, MB (Linux /proc; NaN elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        import os

        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return math.nan
