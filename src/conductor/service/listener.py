"""``conductor listen``: one recipient of the world model.

Subscribes to the edge's PUB socket, gives each update the multicast downlink's
emulated delay and loss (switchable off), deserializes it (``conductor.edge.wire``,
typed errors counted, never fatal) and measures, per update, the AoI from the oldest
fused sense time to the moment it is decoded here: ``t_decoded - t_represent``.
Gaps are sequence numbers the socket never delivered (world models the edge
published that this reader missed: it fell behind its high-water mark); radio
losses are counted apart. The edge numbers world models, not cycles, so a cycle
without a new model is no gap; when the edge re-sends its latest model in such a
cycle (``serve``'s repeat), a copy this reader already has counts as ``repeats``.

``stall`` makes a recipient that subscribes and never reads (the slow-subscriber
fault): the edge must not notice.
"""

from __future__ import annotations

import csv
import math
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from conductor.network.aoi import AOI_BOUND_MS
from conductor.service.ops import (
    DEFAULT_DOWNLINK,
    JsonLog,
    StopFlag,
    client_socket,
    percentiles,
)
from conductor.service.radio import DelayLine, DownlinkRadio


@dataclass(frozen=True)
class ListenConfig:
    downlink: str = DEFAULT_DOWNLINK
    radio: bool = True
    bound_ms: float = AOI_BOUND_MS
    rcvhwm: int = 64
    stall: bool = False
    seed: int = 0
    log: Path | None = None  # per-update CSV
    tracks_out: Path | None = None  # per-update track ids and centres (.npz)
    curve: Path | None = None  # folder with edge.curve.pub: an encrypted downlink


@dataclass(frozen=True)
class Row:
    sequence: int
    t_represent: float
    t_publish: float
    t_received: float
    t_decoded: float
    aoi_ms: float
    k_cav: int
    tracks: int
    next_selected: int
    bytes: int


@dataclass
class Listener:
    config: ListenConfig = field(default_factory=ListenConfig)
    log: JsonLog = field(default_factory=lambda: JsonLog("listener"))

    def __post_init__(self) -> None:
        self.radio = DownlinkRadio(
            np.random.default_rng(self.config.seed), enabled=self.config.radio
        )
        self.line: DelayLine[tuple[bytes, float]] = DelayLine(4096)
        self.rows: list[Row] = []
        self.counts: Counter = Counter()
        self._last_seq: int | None = None
        self._tracks: list[tuple[float, np.ndarray, np.ndarray]] = []

    def run(self, stop: StopFlag) -> dict:
        import zmq

        cfg = self.config
        sub = client_socket(zmq.SUB, cfg.downlink, cfg.curve, RCVHWM=cfg.rcvhwm)
        self.log("start", downlink=cfg.downlink, radio=cfg.radio, stall=cfg.stall)
        try:
            while not stop:
                if cfg.stall:
                    stop.wait(0.2)
                    continue
                if sub.poll(10):
                    while True:
                        try:
                            data = sub.recv(zmq.NOBLOCK)
                        except zmq.Again:
                            break
                        self._received(data, time.time())
                for _release, (data, t_recv) in self.line.pop_ready(time.time()):
                    self._decode(data, t_recv)
        finally:
            sub.close(0)
        summary = self.summary(stop.signal or "time")
        self.log("summary", **summary)
        if cfg.log is not None:
            self.write_log(cfg.log)
        if cfg.tracks_out is not None:
            self.write_tracks(cfg.tracks_out)
        return summary

    def _received(self, data: bytes, t: float) -> None:
        self.counts["received"] += 1
        delay = self.radio.delay_s(len(data))
        if delay is None:
            self.counts["radio_lost"] += 1
            return
        self.line.push((data, t), t + delay)

    def _decode(self, data: bytes, t_recv: float) -> None:
        from conductor.edge.wire import WireError, deserialize

        try:
            pub = deserialize(data)
        except WireError as exc:
            self.counts["decode_errors"] += 1
            self.log("decode_error", warn=True, error=str(exc)[:200])
            return
        t_done = time.time()
        w = pub.world
        if self._last_seq is not None:
            if pub.sequence == self._last_seq:
                self.counts["repeats"] += 1  # the edge re-sent its latest (serve)
                return
            if pub.sequence < self._last_seq:
                self.counts["out_of_order"] += 1
                return
            self.counts["gaps"] += pub.sequence - self._last_seq - 1
        self._last_seq = pub.sequence
        self.counts["decoded"] += 1
        aoi = (t_done - w.t_represent) * 1e3
        self.rows.append(
            Row(
                pub.sequence, w.t_represent, w.t_publish, t_recv, t_done, aoi, w.k_cav,
                len(w.tracks), len(w.next_selected_ids), len(data),
            )
        )  # fmt: skip
        if self.config.tracks_out is not None:
            self._tracks.append(
                (w.t_represent, w.tracks.ids.copy(), w.tracks.boxes[:, :2].astype(np.float32))
            )

    def summary(self, stopped_by: str = "time") -> dict:
        aoi = np.array([r.aoi_ms for r in self.rows])
        gaps_dt = np.diff([r.t_decoded for r in self.rows]) * 1e3
        bound = self.config.bound_ms
        return {
            "updates": len(self.rows),
            "counts": dict(self.counts),
            "aoi_ms": percentiles(aoi),
            "compliance": float(np.mean(aoi <= bound)) if aoi.size else math.nan,
            "bound_ms": bound,
            "inter_update_ms": percentiles(gaps_dt),
            "k_cav_mean": float(np.mean([r.k_cav for r in self.rows])) if self.rows else math.nan,
            "tracks_mean": float(np.mean([r.tracks for r in self.rows])) if self.rows else math.nan,
            "stopped_by": stopped_by,
        }

    def write_log(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as fh:
            fields = list(Row.__dataclass_fields__)
            w = csv.DictWriter(fh, fieldnames=fields)
            w.writeheader()
            for r in self.rows:
                w.writerow(asdict(r))

    def write_tracks(self, path: Path) -> None:
        sizes = np.array([len(ids) for _, ids, _ in self._tracks], np.int64)
        np.savez_compressed(
            path,
            t=np.array([t for t, _, _ in self._tracks], np.float64),
            sizes=sizes,
            ids=np.concatenate([ids for _, ids, _ in self._tracks])
            if self._tracks
            else np.zeros(0, np.int64),
            xy=np.concatenate([xy for _, _, xy in self._tracks])
            if self._tracks
            else np.zeros((0, 2), np.float32),
        )
