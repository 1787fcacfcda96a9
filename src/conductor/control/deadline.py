"""The edge's compute target D_t: fixed (the paper's 130 ms) or adapted to the network.

The paper fixes D = 130 ms and names the limit itself (§6): when the network's tail
grows, a fixed D lets the AoI pass its bound; when it shrinks, the edge leaves time
unused. ``NetworkDeadline`` sets

    D_t = Z − q99(recent AoI − edge compute) − margin, clamped to [min_ms, max_ms],

the recent non-edge terms being exactly the AoI composer's (backbone + uplink + skew
+ serialize + downlink + deserialize + consume lag + drop penalty) of the last
``window`` published updates. Before ``min_samples`` updates it plans with
``initial_ms``. The quantile of the sum is taken directly (not a sum of per-term
quantiles). Until the window has filled, a high quantile of a few deliveries is about
their maximum: the maximum of 5 lies below the true q99 with probability 0.99⁵ ≈ 0.95,
and the next delivery passes it one time in six. ``small_sample="prediction"`` makes
the tail at least the one-sided normal prediction bound of the next delivery, mean +
t₍q, n−1₎ · s · √(1 + 1/n), while fewer than ``window`` deliveries are in; the default
``"empirical"`` keeps the sample quantile alone, because the bound's caution during
the first 50 deliveries costs more cooperation than the few late updates it saves
(``decisions/2026-12-21-small-sample-tail.md``). The quantile is 0.99, not 0.95:
compliance counts every update, and with a 5 % downlink loss the lost world models (a
cycle more of AoI each) sit right at the 0.95 quantile (chosen on dev seeds;
``docs/decisions/2026-12-20-repeated-views.md``).

Z is the AoI bound of the tightest recipient: the paper's braking-reserve rule, the
distance a vehicle covers while the world model ages, 4.2 m (300 ms at the paper's
14 m/s), so Z = min(300 ms, 4.2 m / v) for the fastest recipient (150 ms at 28 m/s; the
issue's 143 ms reads the reserve as 4 m). ``RecipientSpeeds`` estimates each
contributor's speed from its uplinked poses over at least ``baseline_s`` (so that a
0.2 m localization error does not read as metres per second).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import t as student_t

from conductor.core.errors import ConfigError
from conductor.network.aoi import AOI_BOUND_MS

BRAKING_RESERVE_M = 4.2  # the distance the paper's 300 ms bound allows at 14 m/s


def aoi_bound_ms(
    speed_mps: float, reserve_m: float = BRAKING_RESERVE_M, cap_ms: float = AOI_BOUND_MS
) -> float:
    """The AoI bound of a recipient at ``speed_mps``: min(cap, reserve / speed)."""
    if not np.isfinite(speed_mps) or speed_mps <= reserve_m / cap_ms * 1e3:
        return float(cap_ms)
    return float(1e3 * reserve_m / speed_mps)


SMALL_SAMPLE_RULES = ("prediction", "empirical")


@dataclass(frozen=True)
class DeadlineConfig:
    initial_ms: float = 130.0
    min_ms: float = 40.0
    max_ms: float = 250.0
    margin_ms: float = 15.0  # chosen on dev seeds (decisions/2026-12-20-repeated-views.md)
    window: int = 50
    min_samples: int = 5  # a high quantile of 5 deliveries is about their max: conservative
    quantile: float = 0.99  # 0.95 until 2026-12-20 (decisions/2026-12-20-repeated-views.md)
    # "empirical": the sample quantile alone; "prediction": at least the normal
    # prediction bound until the window fills (decisions/2026-12-21-small-sample-tail.md)
    small_sample: str = "empirical"

    def __post_init__(self) -> None:
        if not 0 < self.min_ms <= self.initial_ms <= self.max_ms:
            raise ConfigError("the deadline needs 0 < min_ms <= initial_ms <= max_ms")
        if not 0.5 <= self.quantile < 1.0:
            raise ConfigError("the deadline's quantile must be in [0.5, 1)")
        if self.window < self.min_samples or self.min_samples < 1:
            raise ConfigError("the deadline needs window >= min_samples >= 1")
        if self.small_sample not in SMALL_SAMPLE_RULES:
            raise ConfigError(
                f"unknown small_sample rule {self.small_sample!r}; "
                f"choose one of {', '.join(SMALL_SAMPLE_RULES)}"
            )


def prediction_bound(samples: np.ndarray, quantile: float) -> float:
    """The one-sided normal prediction bound of the next sample at ``quantile``:
    mean + t(quantile, n − 1) · s · √(1 + 1/n); needs n ≥ 2 (nan below)."""
    n = len(samples)
    if n < 2:
        return float("nan")
    s = float(np.std(samples, ddof=1))
    return float(np.mean(samples) + student_t.ppf(quantile, n - 1) * s * np.sqrt(1 + 1 / n))


@dataclass
class NetworkDeadline:
    config: DeadlineConfig = field(default_factory=DeadlineConfig)
    bound_ms: float = AOI_BOUND_MS  # Z: the tightest recipient's bound
    _non_edge: deque = field(default_factory=deque)

    def observe(self, aoi_ms: float, edge_ms: float) -> None:
        """One published update's AoI and its edge compute."""
        rest = aoi_ms - edge_ms
        if not np.isfinite(rest) or rest < 0:
            return
        self._non_edge.append(float(rest))
        while len(self._non_edge) > self.config.window:
            self._non_edge.popleft()

    def set_bound(self, bound_ms: float) -> None:
        if np.isfinite(bound_ms) and bound_ms > 0:
            self.bound_ms = float(bound_ms)

    @property
    def network_p95_ms(self) -> float:
        cfg = self.config
        n = len(self._non_edge)
        if n < cfg.min_samples:
            return float("nan")
        samples = np.array(self._non_edge)
        tail = float(np.quantile(samples, cfg.quantile))
        if cfg.small_sample == "prediction" and n < cfg.window:
            tail = max(tail, prediction_bound(samples, cfg.quantile))
        return tail

    @property
    def deadline_ms(self) -> float:
        cfg = self.config
        tail = self.network_p95_ms
        if not np.isfinite(tail):
            return min(cfg.initial_ms, max(cfg.min_ms, self.bound_ms - cfg.margin_ms))
        return float(np.clip(self.bound_ms - tail - cfg.margin_ms, cfg.min_ms, cfg.max_ms))


@dataclass
class RecipientSpeeds:
    """Each agent's speed from its reported poses, over at least ``baseline_s``."""

    baseline_s: float = 0.5
    history: int = 12
    _poses: dict[int, deque] = field(default_factory=dict)
    max_agents: int = 4096

    def observe(self, agent_id: int, t: float, xy: np.ndarray) -> None:
        if not (np.isfinite(t) and np.all(np.isfinite(xy))):
            return
        if agent_id not in self._poses:
            if len(self._poses) >= self.max_agents:
                return
            self._poses[agent_id] = deque(maxlen=self.history)
        q = self._poses[agent_id]
        if q and t <= q[-1][0]:
            return
        q.append((float(t), np.asarray(xy, float)[:2].copy()))

    def speed(self, agent_id: int) -> float:
        q = self._poses.get(agent_id)
        if not q:
            return 0.0
        (t0, p0), (t1, p1) = q[0], q[-1]  # the oldest pose kept and the newest
        if t1 - t0 < self.baseline_s:
            return 0.0  # not enough history yet
        return float(np.hypot(*(p1 - p0)) / (t1 - t0))

    def fastest(self) -> float:
        return max((self.speed(a) for a in self._poses), default=0.0)

    def forget_before(self, t: float) -> None:
        """Drop the agents whose newest pose is older than ``t`` (they left)."""
        for a in [a for a, q in self._poses.items() if q[-1][0] < t]:
            del self._poses[a]
