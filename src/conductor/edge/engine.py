"""The one run loop: contributor messages → uplink → jitter buffer → step → downlink.

Every run goes through :class:`ReplayEngine` (``demo``, ``run``, every ``reproduce``
cell; later the closed loop and the service). Per 10 Hz frame of already-encoded
contributor messages (encoding is each contributor's own compute):

1. the transport makes each message's :class:`~conductor.network.transport.Trip`: one
   encoder time and one uplink draw, which decides whether and when the message
   reaches the edge *and* is that message's uplink age;
2. arrived messages enter the jitter buffer at their arrival time; the cycle closes
   ``cycle_s`` after sensing and drains what has arrived;
3. ``EdgePipeline.step`` runs (a cycle whose RSU message is missing or inadmissible,
   or whose clock goes backwards, is skipped and counted: nothing changes);
4. the AoI is composed from the trips of exactly the messages the update fused, plus
   the downlink draw of its published world model.

``uplink_load`` says how many uplinks are active when a message is sent: "all" (every
cooperating agent uploads each cycle, as this system's contributors do: the edge
needs every PSM to select) or "selected" (the paper's assumption that the filter
shrinks the active count to the contributors fused in the previous update).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from conductor.core.contracts import FeatureMessage, Frame
from conductor.core.errors import TimeOrderError
from conductor.edge.admission import NoAnchorError
from conductor.edge.jitter_buffer import JitterBuffer, JitterConfig
from conductor.edge.pipeline import EdgePipeline, StepResult
from conductor.network.aoi import AoIModel, AoISample
from conductor.network.transport import Trip
from conductor.perception.encoded import EncodedFrame

UplinkLoad = Literal["all", "selected"]


class Transport(Protocol):
    """The network seam: messages' trips to the edge, the published model's delivery."""

    def trips(
        self, messages: Sequence[FeatureMessage], n_active: int, rng: np.random.Generator
    ) -> list[Trip]: ...

    def compose(
        self, fused: Sequence[Trip], edge_ms: float, rng: np.random.Generator, recipients: int
    ) -> AoISample: ...


@dataclass(frozen=True)
class EngineConfig:
    cycle_s: float = 0.1  # the edge cycle closes this long after sensing
    uplink_load: UplinkLoad = "all"


@dataclass(frozen=True)
class Update:
    """One published update: the frame it fused, the step's result, its AoI."""

    frame: Frame
    result: StepResult
    aoi: AoISample
    fused: tuple[Trip, ...]


@dataclass
class ReplayEngine:
    """``on_frame`` sees each frame before its step (the evaluation's oracle takes its
    ground truth there); the edge itself only sees the drained messages."""

    pipeline: EdgePipeline
    rng: np.random.Generator
    transport: Transport = field(default_factory=AoIModel)
    config: EngineConfig = field(default_factory=EngineConfig)
    on_frame: Callable[[Frame], None] | None = None
    skipped: Counter = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self.buffer = JitterBuffer(JitterConfig(rsu_id=self.pipeline.rsu_id))
        self._trips: dict[tuple[int, float], Trip] = {}
        self._last_fused = 0

    def run(self, frames: Iterable[EncodedFrame]) -> Iterator[Update]:
        for encoded in frames:
            update = self.cycle(encoded)
            if update is not None:
                yield update

    def cycle(self, encoded: EncodedFrame) -> Update | None:
        """One frame through the loop; None when the cycle could not publish."""
        frame = encoded.frame
        now = frame.t + self.config.cycle_s
        if not now >= self.buffer.clock:  # backwards or NaN: the cycle cannot run
            self.skipped["clock_backwards"] += 1
            return None
        n = len(encoded.messages)
        busy = n if self.config.uplink_load == "all" or not self._last_fused else self._last_fused
        for trip in self.transport.trips(encoded.messages, busy, self.rng):
            if trip.arrived and self.buffer.push(trip.message, trip.arrival, now):
                self._trips[(trip.message.agent_id, trip.message.t_sense)] = trip
        messages = self.buffer.drain(now)
        self._forget_before(now - self.buffer.config.max_age_s)
        has_rsu = any(m.agent_id == self.pipeline.rsu_id for m in messages)
        if not messages:
            self.skipped["no_rsu_message"] += 1
            return None
        if self.on_frame is not None:
            self.on_frame(frame)
        try:
            result = self.pipeline.step(messages, now=now)
        except NoAnchorError:  # no RSU message and nothing to fuse without it
            self.skipped["no_valid_rsu_message" if has_rsu else "no_rsu_message"] += 1
            return None
        except TimeOrderError:  # a frame whose time goes backwards (e.g. a bad recording)
            self.skipped["clock_backwards"] += 1
            return None
        by_agent = {m.agent_id: self._trips[(m.agent_id, m.t_sense)] for m in messages}
        # (an RSU whose message was missing is the canvas's anchor, not a fused trip)
        fused = tuple(by_agent[i] for i in result.decision.selected_ids if i in by_agent)
        self._last_fused = len(fused)
        recipients = max(1, n - 1)
        aoi = self.transport.compose(fused, result.timings.total, self.rng, recipients)
        self.pipeline.controller.observe_delivery(aoi.total, aoi.edge, result.decision.age_ms)
        return Update(frame, result, aoi, fused)

    def _forget_before(self, t: float) -> None:
        self._trips = {k: v for k, v in self._trips.items() if k[1] >= t}
