"""The runtime controller: Algorithm 1 of the paper, and the union/joint variant beside it.

``ControllerConfig(m_estimate="paper", utility="paper")`` is Algorithm 1 exactly as the
paper writes it (below). The default, ``m_estimate="union", utility="joint"``, changes
two things (``docs/decisions/2026-12-17-controller-v2.md``):

* M̂(K_cav) counts the union of views (:mod:`conductor.control.track_estimate`), not
  ρ̄ tracks per contributor;
* U(K_cav) = w · B(K_cav) + min(n(B), divergent share · M̂): the new objects the first
  K_cav picks of the occlusion-aware order bring into the RSU's blind cells
  (:class:`~conductor.control.selection.Contributions`, diminishing along the order),
  each worth ``object_weight`` fresh predictions, plus the fresh predictions the
  remaining budget buys. Every K_cav from 0 to the CAVs inside the distance gate is a
  candidate, and ties go to the *smaller* K_cav (a CAV that adds nothing is not fused).
  ``view_decay`` r > 0 also values repeated views: the n-th further view of an object
  the order has brought in is worth rⁿ of a new one (``Contributions.views_added``);
  0.25 by default, chosen on dev seeds (``docs/decisions/2026-12-20-repeated-views.md``).

Algorithm 1. Before fusion (``plan``): with ρ̄ the rolling tracks-per-contributor ratio over the
last 20 updates and M̂(K) = ρ̄K + max(0.1ρ̄K, 2), every candidate K_cav ∈ {0, 2, 4, 8, 12}
(capped by the CAVs available) gets Ĉ = c_filt + c_fuse(K_cav) + c_det + c_track(M̂);
candidates with Ĉ + c_oh > D are skipped; the budget B = D − Ĉ − c_oh buys
n(B) fresh predictions at c_pred(n) ≤ B, and the utility U = min(n(B), expected
divergent tracks) is maximised, ties going to the larger K_cav.
After fusion, detection and tracking (``schedule``): divergent tracks are ranked by
risk and receive fresh predictions greedily within B_res = D − C_measured; the
rest reuse their cache, or fall back to the linear or stationary predictor.

Online fusion refit (the authors' controller does the same): every update reports
its measured (K_cav, fusion ms); once the last 20 pairs hold ≥ 5 with std(K_cav) >
0.5, c_fuse is the least-squares line through them, otherwise the profile's line
shifted by the mean recent residual; floored at 5 ms.

Tail margins (this project's addition; ``tail_quantile`` = None turns them off): the
target is a p95, and on shared hardware some updates stall whatever K is. The
controller keeps the last 20 residuals of its pre-prediction estimate (measured
filter..track − Ĉ of the chosen K) and of its prediction cost (measured − c_pred(n));
their 0.95 quantile (the p95 the deadline is held to), when positive, is held
back from D in the K search and in B_res. With an exact cost model (modelled stage
times) both margins are zero and Algorithm 1 is unchanged.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from conductor.control.cost_model import CostProfile
from conductor.control.cost_refit import StageScales, measured_terms
from conductor.control.deadline import DeadlineConfig, NetworkDeadline
from conductor.control.message_age import set_age_ms
from conductor.control.selection import Contributions
from conductor.control.track_estimate import TrackEstimate
from conductor.core.contracts import StageTimings
from conductor.core.errors import ConfigError

MEstimate = Literal["paper", "union"]
Utility = Literal["paper", "joint"]
DeadlineMode = Literal["fixed", "network"]
Refit = Literal["fuse", "stages"]


@dataclass(frozen=True)
class ControllerConfig:
    deadline_ms: float = 130.0
    k_candidates: tuple[int, ...] = (0, 2, 4, 8, 12)
    rho_window: int = 20
    initial_rho: float = 4.0
    initial_divergent_share: float = 0.5
    fuse_refit: bool = True
    fuse_window: int = 20
    fuse_min_pairs: int = 5
    fuse_floor_ms: float = 5.0
    tail_quantile: float | None = 0.95  # None: plan with the cost model alone
    tail_window: int = 20
    tail_min_samples: int = 5
    m_estimate: MEstimate = "union"  # "paper": M̂ = ρ̄K + max(0.1ρ̄K, 2)
    utility: Utility = "joint"  # "paper": U = min(n(B), divergent share · M̂)
    # joint: a new object is worth this many fresh predictions (chosen on dev seeds)
    object_weight: float = 8.0
    # "fixed": D = deadline_ms always (the paper); "network": D_t from the recent AoI's
    # non-edge tail and the tightest recipient's bound (control.deadline), starting at
    # deadline_ms
    deadline_mode: DeadlineMode = "network"
    deadline: DeadlineConfig | None = None  # None: DeadlineConfig(initial_ms=deadline_ms)
    # "fuse": the authors' online line refit of c_fuse alone (fuse_refit, below);
    # "stages": a forgetting scale on every eq. 1 term (control.cost_refit)
    refit: Refit = "stages"
    refit_forgetting: float = 0.7
    # joint: the n-th repeated view of an object already brought in is worth
    # view_decayⁿ of a new one (0: repeated views add nothing; chosen on dev seeds)
    view_decay: float = 0.25
    # network D_t: each candidate set also pays the age its oldest CAV message adds to
    # the AoI (control.message_age), which D_t's tail then leaves out; the K search
    # compares the occlusion-aware order with orders restricted to up to ``age_caps``
    # younger age limits. False: the tail holds every message's age (before 2026-12-21)
    age_pricing: bool = True
    age_caps: int = 16  # chosen on dev seeds (decisions/2026-12-21-age-priced-selection.md)

    def __post_init__(self) -> None:
        if self.m_estimate not in ("paper", "union"):
            raise ConfigError(f"m_estimate must be 'paper' or 'union', got {self.m_estimate!r}")
        if self.utility not in ("paper", "joint"):
            raise ConfigError(f"utility must be 'paper' or 'joint', got {self.utility!r}")
        if not 0.0 <= self.object_weight < 1e6:
            raise ConfigError("object_weight must be >= 0")
        if not 0.0 <= self.view_decay < 1.0:
            raise ConfigError(f"view_decay must be in [0, 1), got {self.view_decay!r}")
        if self.deadline_ms <= 0:
            raise ConfigError("deadline_ms must be > 0")
        if not 1 <= self.age_caps <= 64:
            raise ConfigError(f"age_caps must be in [1, 64], got {self.age_caps!r}")
        if self.refit not in ("fuse", "stages"):
            raise ConfigError(f"refit must be 'fuse' or 'stages', got {self.refit!r}")
        if self.deadline_mode not in ("fixed", "network"):
            raise ConfigError(
                f"deadline_mode must be 'fixed' or 'network', got {self.deadline_mode!r}"
            )

    @property
    def is_paper(self) -> bool:
        """Algorithm 1 exactly as the paper writes it."""
        return (
            self.m_estimate == "paper"
            and self.utility == "paper"
            and self.deadline_mode == "fixed"
            and self.refit == "fuse"
        )

    @property
    def prices_age(self) -> bool:
        """Whether candidate sets pay their message age (only against the network D_t,
        an AoI budget; the fixed D is the paper's compute target)."""
        return self.age_pricing and self.deadline_mode == "network"

    def deadline_config(self) -> DeadlineConfig:
        if self.deadline is not None:
            return self.deadline
        d = DeadlineConfig()
        lo, hi = min(d.min_ms, self.deadline_ms), max(d.max_ms, self.deadline_ms)
        return DeadlineConfig(initial_ms=self.deadline_ms, min_ms=lo, max_ms=hi)


PAPER_ALGORITHM_1 = ControllerConfig(
    m_estimate="paper", utility="paper", deadline_mode="fixed", refit="fuse", age_pricing=False
)


@dataclass(frozen=True)
class Plan:
    """The pre-fusion decision: K*_cav, the estimated costs and the candidates tried.

    ``m_hat`` is the estimate the plan used; ``m_hat_paper`` / ``m_hat_union`` both
    estimators' raw values for the chosen K_cav (the union one without slack; NaN
    without evidence), so their errors can be compared on one run; ``objects`` the new
    objects the chosen picks bring (joint utility)."""

    k_cav: int
    m_hat: float
    estimated_ms: float
    budget_ms: float
    utility: float
    candidates: tuple[tuple[int, float, float], ...]  # (K_cav, Ĉ + c_oh, utility)
    m_hat_paper: float = float("nan")
    m_hat_union: float = float("nan")
    objects: int = 0
    # age pricing: the restricted order's age limit, and the age the chosen set adds
    age_cap_ms: float = float("inf")
    age_ms: float = 0.0


def affordable_predictions(profile: CostProfile, budget_ms: float) -> int:
    """Largest n with c_pred(n) ≤ budget (0 when even one does not fit)."""
    a = profile.predict.intercept
    b = profile.predict.slopes[0] if profile.predict.slopes else 0.0
    if budget_ms < a + b:
        return 0
    return int(1e9) if b <= 0 else int((budget_ms - a) // b)


@dataclass
class Controller:
    profile: CostProfile
    config: ControllerConfig = field(default_factory=ControllerConfig)
    _div: deque = field(default_factory=deque)
    _fuse: deque = field(default_factory=deque)  # (K_cav, measured fusion ms)
    _pre_residual: deque = field(default_factory=deque)  # measured − Ĉ, ms
    _pred_residual: deque = field(default_factory=deque)  # measured − c_pred(n), ms

    def __post_init__(self) -> None:
        cfg = self.config
        self.tracks = TrackEstimate(cfg.rho_window, cfg.initial_rho)
        self._last_union_raw: float | None = None
        self.network = NetworkDeadline(cfg.deadline_config())
        self.scales = StageScales(cfg.refit_forgetting)
        # |planned − measured| / measured of the update's stage times at its own load,
        # before this update refits the scales (NaN until the first observation)
        self.last_cost_error = float("nan")
        self.orders = self.picks = 0  # the latest K search's orders and picks (its c_plan)

    def _scale(self, term: str) -> float:
        return self.scales.scale(term) if self.config.refit == "stages" else 1.0

    def predict_cost(self, n: int) -> float:
        """c_pred(n) as the controller plans it (scaled under the stage refit)."""
        return self._scale("predict") * self.profile.predict(n)

    def affordable(self, budget_ms: float) -> int:
        """Largest n whose planned c_pred(n) fits ``budget_ms``."""
        return affordable_predictions(self.profile, budget_ms / self._scale("predict"))

    def pre_prediction(self, n_agents: int, k_cav: int, m_hat: float) -> float:
        """Ĉ + c_oh of a candidate K_cav, as planned (profile, refits)."""
        p = self.profile
        if self.config.refit == "fuse":
            c_hat = p.pre_prediction(n_agents, self.m_prev, k_cav, m_hat, self.fuse_cost(k_cav))
            return c_hat + p.plan_ms(self.orders, self.picks) + p.overhead()
        s = self._scale
        return (
            s("filter") * (p.filter(n_agents, self.m_prev) + p.plan_ms(self.orders, self.picks))
            + self.fuse_cost(k_cav)
            + s("detect") * p.detect()
            + s("track") * p.track(m_hat)
            + s("overhead") * p.overhead()
        )

    @property
    def deadline_ms(self) -> float:
        """D for this update: the configured one, or the network-adaptive D_t."""
        if self.config.deadline_mode == "fixed":
            return self.config.deadline_ms
        return self.network.deadline_ms

    def observe_delivery(self, aoi_ms: float, edge_ms: float, age_ms: float = 0.0) -> None:
        """One published update's AoI, edge compute and the age its fused CAV messages
        added (``Decision.age_ms``; left out of D_t's tail when ages are priced)."""
        priced = age_ms if self.config.prices_age and np.isfinite(age_ms) else 0.0
        self.network.observe(aoi_ms, edge_ms + max(priced, 0.0))

    def observe_bound(self, bound_ms: float) -> None:
        """The tightest recipient's AoI bound Z (the network-adaptive D_t)."""
        self.network.set_bound(bound_ms)

    @property
    def rho(self) -> float:
        return self.tracks.rho

    @property
    def m_prev(self) -> float:
        return self.tracks.m_prev

    @property
    def divergent_share(self) -> float:
        return float(np.mean(self._div)) if self._div else self.config.initial_divergent_share

    def fuse_cost(self, k_cav: int) -> float:
        """c_fuse(K_cav) the controller plans with: the profile's, or the online refit."""
        base = self.profile.fuse(k_cav)
        cfg = self.config
        if cfg.refit == "stages":
            return self._scale("fuse") * base
        if not cfg.fuse_refit or len(self._fuse) < cfg.fuse_min_pairs:
            return base
        pairs = np.array(self._fuse, dtype=float)
        k, ms = pairs[:, 0], pairs[:, 1]
        if k.std() > 0.5:
            slope, intercept = np.polyfit(k, ms, 1)
            return max(cfg.fuse_floor_ms, float(intercept + slope * k_cav))
        line = np.array([self.profile.fuse(int(x)) for x in k])
        return max(cfg.fuse_floor_ms, base + float(np.mean(ms - line)))

    def _margin(self, residuals: deque) -> float:
        cfg = self.config
        if cfg.tail_quantile is None or len(residuals) < cfg.tail_min_samples:
            return 0.0
        return max(0.0, float(np.quantile(np.array(residuals), cfg.tail_quantile)))

    @property
    def plan_margin_ms(self) -> float:
        """Held back from D in the K search: the tail of the pre-prediction residuals."""
        return self._margin(self._pre_residual)

    @property
    def schedule_margin_ms(self) -> float:
        """Held back from B_res: the tail of the prediction-cost residuals."""
        return self._margin(self._pred_residual)

    def observe_costs(
        self, estimated_pre_ms: float, measured_pre_ms: float, fresh: int, predict_ms: float
    ) -> None:
        """Feed back one update's estimate and measurement (for the tail margins)."""
        window = self.config.tail_window
        if np.isfinite(estimated_pre_ms) and np.isfinite(measured_pre_ms):
            self._pre_residual.append(float(measured_pre_ms - estimated_pre_ms))
        if fresh > 0 and np.isfinite(predict_ms):
            self._pred_residual.append(float(predict_ms - self.predict_cost(fresh)))
        for q in (self._pre_residual, self._pred_residual):
            while len(q) > window:
                q.popleft()

    def observe_fuse(self, k_cav: int, fuse_ms: float) -> None:
        """Feed back one update's measured fusion time (for the online refit)."""
        if not np.isfinite(fuse_ms):
            return
        self._fuse.append((float(k_cav), float(fuse_ms)))
        while len(self._fuse) > self.config.fuse_window:
            self._fuse.popleft()

    def affordable_k(self, n_agents: int, n_cav_available: int) -> int:
        """An upper bound on the K_cav any plan can afford this update: the largest
        whose cost fits D with no tracks and no message age (all of them when the
        profile's track cost falls with M), and never below the previous K_cav (the
        union estimate reads the order up to it). The selector's order need not be
        longer."""
        slopes = self.profile.track.slopes
        if slopes and min(slopes) < 0:
            return n_cav_available
        room = self.deadline_ms - self.profile.prediction_reserve_ms - self.plan_margin_ms
        fits = [
            k
            for k in range(1, n_cav_available + 1)
            if self.pre_prediction(n_agents, k, 0.0) <= room
        ]
        return min(n_cav_available, max([0, *fits, self.tracks.k_prev]))

    def plan(
        self, n_agents: int, n_cav_available: int, contributions: Contributions | None = None
    ) -> Plan:
        """K*_cav for this update. ``contributions``: the occlusion-aware order of the
        CAVs inside the distance gate with what each adds; the union estimator and the
        joint utility need it (without it they see no new objects), and with it the
        joint utility's candidates are capped by the CAVs inside the gate."""
        return self.plan_orders(n_agents, n_cav_available, [(float("inf"), contributions)])

    def plan_orders(
        self,
        n_agents: int,
        n_cav_available: int,
        orders: Sequence[tuple[float, Contributions | None]],
        ages_ms: np.ndarray | None = None,
    ) -> Plan:
        """K*_cav over several candidate orders: ``orders`` pairs an age limit with the
        occlusion-aware order of the CAVs no older than it (``control.message_age``),
        youngest limit first; ``ages_ms`` (J,) each CAV's message age. When the
        controller prices ages, each prefix of an order pays the age of its oldest
        member out of D_t, and the best utility over every order and K_cav wins (ties to
        the younger order and the smaller K_cav)."""
        if not orders:
            raise ConfigError("plan_orders needs at least one order")
        # the search's own cost, c_plan, is part of the plan
        self.orders = len(orders)
        self.picks = sum(len(c.order) for _, c in orders if c is not None)
        price = self.config.prices_age and ages_ms is not None
        best: tuple[Plan, Contributions | None] | None = None
        for cap, contributions in orders:
            ages = ages_ms if price else None
            found = self._search(n_agents, n_cav_available, contributions, ages, cap)
            if best is None or found.utility > best[0].utility:
                best = (found, contributions)
        assert best is not None
        chosen, contributions = best
        evidence = contributions if contributions is not None else Contributions.none()
        union_raw = (
            self.tracks.union_raw(chosen.k_cav, evidence)
            if contributions is not None
            else float("nan")
        )
        self._last_union_raw = union_raw if np.isfinite(union_raw) else None
        return replace(chosen, m_hat_paper=self.tracks.paper(chosen.k_cav), m_hat_union=union_raw)

    def _search(
        self,
        n_agents: int,
        n_cav_available: int,
        contributions: Contributions | None,
        ages_ms: np.ndarray | None,
        age_cap_ms: float,
    ) -> Plan:
        """The best K_cav along one order (no state changes)."""
        cfg = self.config
        p = self.profile
        evidence = contributions if contributions is not None else Contributions.none()
        if cfg.utility == "joint":
            cap = len(evidence.order) if contributions is not None else n_cav_available
            ks = list(range(min(cap, n_cav_available) + 1))
        else:
            ks = sorted({min(k, n_cav_available) for k in cfg.k_candidates})
        best: Plan | None = None
        tried = []
        margin = self.plan_margin_ms
        deadline = self.deadline_ms
        for k_cav in ks:
            age = 0.0
            if ages_ms is not None and k_cav > 0:
                age = set_age_ms(ages_ms, evidence.order[:k_cav])
            m_hat = self._estimate(k_cav, evidence)
            total = self.pre_prediction(n_agents, k_cav, m_hat)
            if total + p.prediction_reserve_ms + margin + age > deadline and k_cav > 0:
                tried.append((k_cav, total, float("nan")))
                continue
            budget = deadline - total - margin - age
            fresh = float(min(self.affordable(budget), self.divergent_share * m_hat))
            objects = evidence.objects_added(k_cav)
            if cfg.utility == "joint":
                seen = objects + evidence.views_added(k_cav, cfg.view_decay)
                utility = fresh + cfg.object_weight * seen
            else:
                utility = fresh
            tried.append((k_cav, total, utility))
            # The paper breaks ties toward the larger K_cav; the joint utility toward the
            # smaller (an extra CAV that adds no object only adds cost and staleness).
            if (
                best is None
                or utility > best.utility
                or (cfg.utility == "paper" and utility == best.utility)
            ):
                best = Plan(
                    k_cav, m_hat, total, budget, utility, (), objects=objects,
                    age_cap_ms=age_cap_ms, age_ms=age,
                )  # fmt: skip
        assert best is not None  # K_cav = 0 is always kept
        return replace(best, candidates=tuple(tried))

    def _estimate(self, k_cav: int, evidence: Contributions) -> float:
        if self.config.m_estimate == "paper":
            return self.tracks.paper(k_cav)
        return self.tracks.union(k_cav, evidence)

    def observe(self, contributors: int, tracks: int, divergent: int) -> None:
        """Feed back the update's outcome (ρ = tracks per contributor, the union
        estimator's residual when it planned this update)."""
        self.tracks.observe(contributors - 1, tracks, self._last_union_raw)
        self._last_union_raw = None
        self._div.append(divergent / max(tracks, 1) if tracks else self.divergent_share)
        while len(self._div) > self.config.rho_window:
            self._div.popleft()

    def observe_update(
        self,
        k_cav: int,
        tracks: int,
        counts: dict[str, int],
        timings: StageTimings,
        estimated_pre_ms: float,
        measured_pre_ms: float,
        n_agents: int | None = None,
    ) -> None:
        """All of one update's feedback: the stage scales (with ``n_agents``, the
        update's N), ρ and divergence, the fusion time, the residuals (not while the
        previous update held no tracks — the first update, the tracker's start-up: it
        planned with no track count to go on; Algorithm 1's variant keeps them, as it
        always has)."""
        start_up = self.tracks.start_up and not self.config.is_paper
        if n_agents is not None:
            p, fresh = self.profile, counts["fresh"]
            modelled = {
                "filter": p.filter(n_agents, self.m_prev) + p.plan_ms(self.orders, self.picks),
                "fuse": p.fuse(k_cav),
                "detect": p.detect(),
                "track": p.track(tracks),
                "predict": p.predict(fresh) if fresh > 0 else float("nan"),
                "overhead": p.overhead(),
            }
            measured = measured_terms(timings)
            planned = sum(self._scale(t) * v for t, v in modelled.items() if np.isfinite(v))
            actual = sum(measured[t] for t, v in modelled.items() if np.isfinite(v))
            self.last_cost_error = abs(planned - actual) / actual if actual > 0 else 0.0
            self.scales.observe(modelled, measured)
        self.observe(k_cav + 1, tracks, counts["divergent"])
        self.observe_fuse(k_cav, timings.fuse)
        if not start_up:
            self.observe_costs(estimated_pre_ms, measured_pre_ms, counts["fresh"], timings.predict)

    def schedule(
        self, divergent: np.ndarray, risk: np.ndarray, measured_ms: float, age_ms: float = 0.0
    ) -> np.ndarray:
        """(M,) bool: which tracks get a fresh prediction within B_res = D − C_measured
        (− the fused set's message age, when ages are priced)."""
        spent = measured_ms + (age_ms if self.config.prices_age else 0.0)
        budget = self.deadline_ms - spent - self.schedule_margin_ms
        n = self.affordable(budget)
        fresh = np.zeros(len(divergent), dtype=bool)
        cand = np.nonzero(divergent)[0]
        order = cand[np.argsort(-risk[cand], kind="stable")]
        fresh[order[:n]] = True
        return fresh
