"""Online refit of every stage's cost: one scale per eq. 1 term, with forgetting.

The cost profile says how each stage's time grows with its drivers; what drifts at
run time is mostly *how fast* the hardware runs (another tenant on the edge node,
thermal limits, a CPU instead of the profiled GPU). So each term t of eq. 1 (filter,
fuse, detect, track, predict, overhead) gets a scale

    s_t = Σ λ^i measured_t,i / Σ λ^i modelled_t,i

over the updates so far (i = 0 the latest), the modelled time being the profile's
term at that update's own drivers. With λ = 0.7 an old regime's weight falls below
3 % within 10 updates, so a 1.5× slowdown is absorbed in a few; a term the profile
models as (nearly) free is never rescaled (nothing to divide by). The controller
plans with s_t × c_t(drivers). Measured stage times map onto the terms as the
profiler fits them: filter = decode + filter, overhead = serialize + overhead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from conductor.core.contracts import StageTimings
from conductor.core.errors import ConfigError

TERMS = ("filter", "fuse", "detect", "track", "predict", "overhead")


def measured_terms(t: StageTimings) -> dict[str, float]:
    """An update's measured stage times on eq. 1's terms."""
    return {
        "filter": t.decode + t.filter,
        "fuse": t.fuse,
        "detect": t.detect,
        "track": t.track,
        "predict": t.predict,
        "overhead": t.serialize + t.overhead,
    }


@dataclass
class StageScales:
    forgetting: float = 0.7
    min_modelled_ms: float = 0.05  # below this a term is not rescaled on that update
    floor: float = 0.1
    ceiling: float = 20.0
    _num: dict[str, float] = field(default_factory=dict)
    _den: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 0.0 < self.forgetting < 1.0:
            raise ConfigError("the refit's forgetting factor must be in (0, 1)")

    def observe(self, modelled: dict[str, float], measured: dict[str, float]) -> None:
        """One update: each term's modelled time at its drivers and its measured time."""
        lam = self.forgetting
        for term in TERMS:
            m, y = modelled.get(term, np.nan), measured.get(term, np.nan)
            if not (np.isfinite(m) and np.isfinite(y)) or m < self.min_modelled_ms or y < 0:
                continue
            self._num[term] = lam * self._num.get(term, 0.0) + y
            self._den[term] = lam * self._den.get(term, 0.0) + m

    def scale(self, term: str) -> float:
        den = self._den.get(term, 0.0)
        if den <= 0.0:
            return 1.0
        return float(np.clip(self._num[term] / den, self.floor, self.ceiling))

    def scales(self) -> dict[str, float]:
        return {t: self.scale(t) for t in TERMS}
