"""How many tracks the world will hold with a candidate fused set: M̂(K_cav).

Two estimators, selected by ``ControllerConfig.m_estimate``:

* ``paper`` — Algorithm 1 as the paper writes it: M̂ = ρ̄K + max(0.1ρ̄K, 2), K =
  K_cav + 1 contributors and ρ̄ the rolling tracks-per-contributor ratio. It assumes
  every contributor brings its own ρ̄ tracks; contributors see the same objects, so
  once the RSU alone holds dozens of tracks every K_cav ≥ 2 looks infeasible.
* ``union`` (the default) — tracks grow with the *union* of views: M̂(K_cav) = M_prev +
  (B(K_cav) − B(K_prev)) + slack, where B(k) is the number of new objects the first k
  picks of this update's greedy order bring into the RSU's blind cells
  (:class:`~conductor.control.selection.Contributions`), K_prev the previous update's
  K_cav (its B read on this update's evidence) and slack the 0.95 quantile of the last
  ``window`` residuals M − M̂ (at least ``min_slack``), so the estimate errs on the side
  of the deadline.

Both keep their own residual log, so |M̂ − M| can be reported for either on one run.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from conductor.control.selection import Contributions


@dataclass
class TrackEstimate:
    """Rolling state of both estimators (fed by :meth:`observe` after every update)."""

    window: int = 20
    initial_rho: float = 4.0
    min_slack: float = 2.0
    m_prev: float = 0.0
    k_prev: int = 0
    _rho: deque = field(default_factory=deque)
    _residual: deque = field(default_factory=deque)  # M − M̂_union (raw, before slack)

    updates: int = 0  # updates observed so far

    @property
    def rho(self) -> float:
        return float(np.mean(self._rho)) if self._rho else self.initial_rho

    def paper(self, k_cav: int) -> float:
        """The paper's M̂ = ρ̄K + max(0.1ρ̄K, 2), K = K_cav + 1."""
        rk = self.rho * (k_cav + 1)
        return rk + max(0.1 * rk, 2.0)

    @property
    def start_up(self) -> bool:
        """M_prev is 0 (the first update, the tracker's start-up before it confirms
        anything, an empty junction): an estimate planned now has nothing to
        extrapolate from, and the tracker confirms a whole scene at once, so its
        residual (of tracks, or of stage costs) would inflate a margin for a whole
        window. Such updates leave no residual."""
        return self.m_prev == 0

    @property
    def slack(self) -> float:
        if len(self._residual) < 5:
            return self.min_slack
        return max(self.min_slack, float(np.quantile(np.array(self._residual), 0.95)))

    def union_raw(self, k_cav: int, contributions: Contributions) -> float:
        """M_prev + B(K_cav) − B(K_prev), never below 0 (no slack)."""
        delta = contributions.objects_added(k_cav) - contributions.objects_added(self.k_prev)
        return max(0.0, self.m_prev + delta)

    def union(self, k_cav: int, contributions: Contributions) -> float:
        return self.union_raw(k_cav, contributions) + self.slack

    def observe(self, k_cav: int, tracks: int, raw_union_estimate: float | None) -> None:
        """One update's outcome: its K_cav, its track count, and (when the union
        estimator planned it) the raw estimate it made for that K_cav."""
        start_up = self.start_up
        self.updates += 1
        self._rho.append(tracks / max(k_cav + 1, 1))
        while len(self._rho) > self.window:
            self._rho.popleft()
        if not start_up and raw_union_estimate is not None and np.isfinite(raw_union_estimate):
            self._residual.append(float(tracks - raw_union_estimate))
            while len(self._residual) > self.window:
                self._residual.popleft()
        self.m_prev = float(tracks)
        self.k_prev = int(k_cav)
