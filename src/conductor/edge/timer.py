"""Stage timing behind one interface: measured on this machine, or modelled from a profile.

``EdgePipeline.step`` calls ``lap(stage)`` after each stage and asks the timer for
the compute spent before prediction (the controller's C_measured) and for the
update's :class:`StageTimings`; it never branches on which timer it holds.

* :class:`MeasuredTimer` reads a :class:`Clock` at every lap (this machine's cost).
* :class:`ModelledTimer` ignores the laps and evaluates a cost profile's eq. 1 at the
  update's actual load (N, M_prev, K_cav, M, fresh count): the paper's offline
  profiler replay, so the ``paper-a10`` profile's A10 costs can be evaluated on a CPU.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Literal, Protocol

from conductor.control.cost_model import CostProfile
from conductor.core.clock import Clock, WallClock
from conductor.core.contracts import StageTimings
from conductor.core.errors import ConfigError

Stage = Literal["decode", "filter", "fuse", "detect", "track", "predict", "serialize"]
STAGES: tuple[Stage, ...] = ("decode", "filter", "fuse", "detect", "track", "predict", "serialize")
PRE_PREDICTION: tuple[Stage, ...] = ("decode", "filter", "fuse", "detect", "track")
Timing = Literal["measured", "modelled"]


@dataclass(frozen=True)
class Load:
    """What one update processed: the drivers of eq. 1."""

    n_agents: int
    m_prev: float
    k_cav: int
    tracks: int
    fresh: int = 0
    orders: int = 0  # candidate orders the controller's K search compared (0: no search)
    picks: int = 0  # the greedy picks of those orders, in all


class StageTimer(Protocol):
    def begin(self) -> None: ...

    def lap(self, stage: Stage) -> None: ...

    def pre_prediction_ms(self, load: Load) -> float: ...

    def timings(self, load: Load) -> StageTimings: ...


@dataclass
class MeasuredTimer:
    """Stage times read from ``clock`` (seconds) at each lap, in milliseconds."""

    clock: Clock = field(default_factory=WallClock)
    _last: float = 0.0
    _ms: dict[str, float] = field(default_factory=dict)

    def begin(self) -> None:
        self._ms = {}
        self._last = self.clock.now()

    def lap(self, stage: Stage) -> None:
        now = self.clock.now()
        self._ms[stage] = self._ms.get(stage, 0.0) + (now - self._last) * 1e3
        self._last = now

    def pre_prediction_ms(self, load: Load) -> float:
        return sum(self._ms.get(s, 0.0) for s in PRE_PREDICTION)

    def timings(self, load: Load) -> StageTimings:
        return StageTimings(**{s: self._ms.get(s, 0.0) for s in STAGES})


@dataclass(frozen=True)
class Slowdown:
    """A co-tenant on the edge node: every stage ``factor`` times slower from update
    number ``from_update`` (0-based) on."""

    from_update: int
    factor: float = 1.5

    def __post_init__(self) -> None:
        if self.from_update < 0 or not 0.0 < self.factor <= 100.0:
            raise ConfigError("a slowdown needs from_update >= 0 and 0 < factor <= 100")


@dataclass
class ModelledTimer:
    """Stage times of ``profile`` at the update's load; the laps are ignored.
    ``slowdown`` multiplies every stage from a given update on."""

    profile: CostProfile
    slowdown: Slowdown | None = None
    _updates: int = -1

    def begin(self) -> None:
        self._updates += 1

    def lap(self, stage: Stage) -> None:
        pass

    def pre_prediction_ms(self, load: Load) -> float:
        return self.timings(replace(load, fresh=0)).total

    def timings(self, load: Load) -> StageTimings:
        t = self.profile.stage_timings(
            load.n_agents, load.m_prev, load.k_cav, load.tracks, load.fresh, load.orders,
            load.picks,
        )  # fmt: skip
        slow = self.slowdown
        if slow is None or self._updates < slow.from_update:
            return t
        return StageTimings(**{k: v * slow.factor for k, v in asdict(t).items()})


def make_timer(
    timing: Timing, profile: CostProfile, clock: Clock, slowdown: Slowdown | None = None
) -> StageTimer:
    """The timer a pipeline with ``timing`` uses (``slowdown``: modelled times only)."""
    if timing == "measured":
        if slowdown is not None:
            raise ConfigError("a simulated slowdown needs modelled stage times")
        return MeasuredTimer(clock)
    if timing == "modelled":
        return ModelledTimer(profile, slowdown)
    raise ConfigError(f"timing must be 'measured' or 'modelled', got {timing!r}")
