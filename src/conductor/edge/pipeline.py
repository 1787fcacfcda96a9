"""EdgePipeline: one update of the edge service — the single place stages are composed.

``step(messages, now)`` reads like Fig. 2 of the paper: decode the contributors'
messages (rejecting bad ones), filter (choose K*_cav and the CAVs), fuse in the RSU
frame, detect, track, predict (fresh / cached / linear / stationary under the
budget), serialize the world model. It returns the world model, its bytes, the
per-stage timings and the controller's decision.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from conductor.control.controller import Controller, ControllerConfig
from conductor.control.cost_model import CostProfile
from conductor.control.policy import PolicyConfig
from conductor.control.prediction_cache import CachedForecast, PredictionCache
from conductor.control.risk import risk_scores
from conductor.control.selection import (
    eligible,
    occlusion_scores,
    rsu_blind_cells,
    select_blind_greedy,
    select_random,
    select_shadow_greedy,
    select_top,
    warped_confidence,
)
from conductor.core.clock import Clock, WallClock
from conductor.core.contracts import (
    AgentKind,
    Detections,
    FeatureMessage,
    Forecast,
    PredictionSource,
    StageTimings,
    Tracks,
    WorldModel,
)
from conductor.core.errors import ConductorError
from conductor.edge import wire
from conductor.perception import codec
from conductor.perception.model import WorldFusion
from conductor.prediction import simple
from conductor.prediction.predictor import LearnedPredictor, history_states
from conductor.tracking.tracker import BatchedTracker

MODES = 6
OracleScore = Callable[[Detections], int]


@dataclass(frozen=True)
class Decision:
    k_cav: int
    selected_ids: tuple[int, ...]
    estimated_ms: float
    budget_ms: float
    fresh: int
    cached: int
    linear: int
    stationary: int
    divergent: int
    rejected: int


@dataclass(frozen=True)
class StepResult:
    world: WorldModel
    payload: bytes
    timings: StageTimings
    decision: Decision
    detections: Detections  # the fused detections this update (before tracking)


@dataclass
class EdgePipeline:
    perception: WorldFusion
    predictor: LearnedPredictor | None
    profile: CostProfile
    policy: PolicyConfig
    controller_config: ControllerConfig = field(default_factory=ControllerConfig)
    clock: Clock = field(default_factory=WallClock)
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    distance_gate_m: float = 50.0
    rsu_blind_threshold: float = 0.1
    selection_confidence: float = 0.3  # CAV ψ counted by the blind-cell selector
    blind_reach_cells: int = 1  # RSU evidence this many cells away still covers a cell
    cover_reach_cells: int = 1  # a selected CAV's evidence covers this many cells around it
    eq2_confidence: float = 0.5  # ψ counted by the paper's top-K eq. 2 ("eq2-top-k")
    known_agents: frozenset[int] | None = None  # None: accept any agent id
    # "measured": stage times are this machine's clock; "modelled": they are the cost
    # profile's at the update's actual N, K_cav, M and fresh count (the offline
    # profiler's replay, used to evaluate another machine's profile such as paper-a10).
    timing: Literal["measured", "modelled"] = "measured"

    def __post_init__(self) -> None:
        self.controller = Controller(self.profile, self.controller_config)
        self.tracker = BatchedTracker(clock=self.clock)
        self.cache = PredictionCache()
        if self.timing not in ("measured", "modelled"):
            raise ConductorError(f"timing must be 'measured' or 'modelled', got {self.timing!r}")
        self.rejected: Counter = Counter()
        self.sequence = 0
        self._rsu_conf: np.ndarray | None = None
        self._prev_track_xy = np.zeros((0, 2))  # blockers for the shadow selector

    # ------------------------------------------------------------------ the update
    def step(
        self, messages: list[FeatureMessage], now: float, oracle: OracleScore | None = None
    ) -> StepResult:
        clock = self.clock
        t0 = clock.now()
        decoded, accepted = self._decode(messages)
        t_decode = clock.now()
        selected, plan_ms, budget_ms = self._filter(decoded, accepted, oracle)
        t_filter = clock.now()
        fused = self.perception.fuse_decoded(
            [decoded[i] for i in selected], [accepted[i].pose for i in selected], accepted[0].pose
        )
        t_fuse = clock.now()
        t_represent = min(accepted[i].t_sense for i in selected)
        detections = self.perception.detect(fused, accepted[0].pose, t_represent)
        t_detect = clock.now()
        tracks = self.tracker.update(detections, t_represent)
        t_track = clock.now()
        self._prev_track_xy = tracks.boxes[:, :2].astype(np.float64)
        m_prev = self.controller.m_prev
        k_cav = len(selected) - 1
        if self.timing == "modelled":
            pre = self.profile.stage_timings(len(accepted), m_prev, k_cav, len(tracks), 0)
            measured = pre.total
        else:
            measured = (t_track - t0) * 1e3
        forecast, counts = self._predict(tracks, t_represent, measured, accepted, selected)
        t_predict = clock.now()
        world = WorldModel(
            t_represent,
            max(now, t_represent),
            tracks,
            forecast,
            k_cav,
            np.array([accepted[i].agent_id for i in selected], np.int64),
        )
        payload = wire.serialize(world, self.sequence, self._track_scores(tracks, detections))
        self.sequence += 1
        t_end = clock.now()
        if self.timing == "modelled":
            timings = self.profile.stage_timings(
                len(accepted), m_prev, k_cav, len(tracks), counts["fresh"]
            )
        else:
            timings = StageTimings(
                filter=(t_filter - t_decode) * 1e3,
                decode=(t_decode - t0) * 1e3,
                fuse=(t_fuse - t_filter) * 1e3,
                detect=(t_detect - t_fuse) * 1e3,
                track=(t_track - t_detect) * 1e3,
                predict=(t_predict - t_track) * 1e3,
                serialize=(t_end - t_predict) * 1e3,
            )
        self.controller.observe(len(selected), len(tracks), counts["divergent"])
        self.controller.observe_fuse(k_cav, timings.fuse)
        self.controller.observe_costs(plan_ms, measured, counts["fresh"], timings.predict)
        decision = Decision(
            k_cav=len(selected) - 1,
            selected_ids=tuple(int(accepted[i].agent_id) for i in selected),
            estimated_ms=plan_ms,
            budget_ms=budget_ms,
            rejected=len(messages) - len(accepted),
            **counts,
        )
        return StepResult(world, payload, timings, decision, detections)

    # ------------------------------------------------------------------ stages
    def _decode(
        self, messages: list[FeatureMessage]
    ) -> tuple[list[codec.Decoded], list[FeatureMessage]]:
        """Decode every message; reject (and count) the undecodable and misshapen ones."""
        expect = (self.perception.config.net.compressed_channels,) + (
            self.perception.config.grid.out_size,
        ) * 2
        decoded, accepted = [], []
        rsu_seen = False
        for m in sorted(messages, key=lambda m: (m.kind != AgentKind.RSU, m.agent_id)):
            if self.known_agents is not None and m.agent_id not in self.known_agents:
                self.rejected["unknown_agent"] += 1
                continue
            if m.kind == AgentKind.RSU and rsu_seen:
                self.rejected["second_rsu"] += 1
                continue
            try:
                d = codec.decode(m.payload)
            except codec.CodecError:
                self.rejected["undecodable"] += 1
                continue
            if d.features.shape != expect or d.psm.shape[1:] != expect[1:]:
                self.rejected["wrong_shape"] += 1
                continue
            rsu_seen |= m.kind == AgentKind.RSU
            decoded.append(d)
            accepted.append(m)
        if not accepted or accepted[0].kind != AgentKind.RSU:
            raise ConductorError("no valid RSU message this cycle: nothing to anchor fusion")
        return decoded, accepted

    def _filter(
        self,
        decoded: list[codec.Decoded],
        accepted: list[FeatureMessage],
        oracle: OracleScore | None,
    ) -> tuple[list[int], float, float]:
        """Indices into ``accepted`` to fuse (RSU first), the estimated cost and budget."""
        n_cav = len(accepted) - 1
        policy = self.policy
        plan_ms = budget_ms = float("nan")
        if policy.adaptive_k:
            plan = self.controller.plan(len(accepted), n_cav)
            k = plan.k_cav
            plan_ms, budget_ms = plan.estimated_ms, plan.budget_ms
        elif policy.selector == "all":
            k = n_cav
        else:
            k = min(policy.fixed_k, n_cav)
        cav = np.arange(1, len(accepted))
        grid = self.perception.config.grid
        conf = warped_confidence(
            [d.psm for d in decoded], [m.pose for m in accepted], accepted[0].pose, grid
        )
        self._rsu_conf = conf[0]
        if k == 0 or n_cav == 0:
            return [0], plan_ms, budget_ms
        if policy.selector == "all":
            return [0, *(int(c) for c in cav)], plan_ms, budget_ms
        # Every selector that picks a subset picks among the same candidates: the CAVs
        # within the distance gate. Random and the oracle differ from eq. 2 only in
        # how they choose, so all compare at the same effective K_cav.
        xy = np.array([m.pose[:2, 3] - accepted[0].pose[:2, 3] for m in accepted[1:]])
        ok = eligible(xy, self.distance_gate_m)
        if policy.selector == "random":
            chosen = cav[select_random(n_cav, ok, k, self.rng)]
        elif policy.selector == "occlusion":
            blind = rsu_blind_cells(conf[0], self.rsu_blind_threshold, self.blind_reach_cells)
            chosen = cav[
                select_blind_greedy(
                    conf[1:], blind, ok, k, self.selection_confidence, self.cover_reach_cells
                )
            ]
        elif policy.selector == "eq2":
            scores = occlusion_scores(conf[1:], conf[0], self.eq2_confidence)
            chosen = cav[select_top(scores, ok, k)]
        elif policy.selector == "shadow":
            blockers = self._prev_track_xy - accepted[0].pose[:2, 3]
            chosen = cav[select_shadow_greedy(xy, blockers, ok, k, grid.half_extent)]
        else:  # oracle: greedy forward selection by marginal correct detections
            if oracle is None:
                raise ConductorError("the oracle selector needs ground truth for every step")
            chosen_list: list[int] = []
            for _ in range(min(k, int(ok.sum()))):
                best, best_score = -1, -1
                for c in cav[ok]:
                    if c in chosen_list:
                        continue
                    idx = [0, *chosen_list, int(c)]
                    feats = self.perception.fuse_decoded(
                        [decoded[i] for i in idx],
                        [accepted[i].pose for i in idx],
                        accepted[0].pose,
                    )
                    score = oracle(self.perception.detect(feats, accepted[0].pose, 0.0))
                    if score > best_score:
                        best, best_score = int(c), score
                chosen_list.append(best)
            chosen = np.array(chosen_list, dtype=int)
        return [0, *sorted(int(c) for c in chosen)], plan_ms, budget_ms

    def _predict(
        self,
        tracks: Tracks,
        t: float,
        measured_ms: float,
        accepted: list[FeatureMessage],
        selected: list[int],
    ) -> tuple[Forecast, dict[str, int]]:
        m = len(tracks)
        steps = simple.HORIZON_STEPS
        traj = np.zeros((m, MODES, steps, 2), np.float32)
        probs = np.zeros((m, MODES), np.float32)
        source = np.full(m, PredictionSource.LINEAR, np.int8)
        still = simple.is_stationary(tracks)
        divergent = self.cache.divergent(tracks, t) & ~still
        if self.policy.adaptive_prediction:
            risk = self._risk(tracks, accepted)
            fresh = self.controller.schedule(divergent, risk, measured_ms)
        else:
            fresh = ~still
        if self.predictor is None:
            fresh[:] = False
        cached = ~still & ~fresh & ~divergent
        linear = ~still & ~fresh & divergent
        cv = simple.constant_velocity(tracks, t)
        sv = simple.stationary(tracks, t)
        for rows, fc in ((linear, cv), (still, sv)):
            traj[rows] = fc.trajectories[rows][:, [0] * MODES]
            probs[rows, 0] = 1.0
        source[still] = PredictionSource.STATIONARY
        rows_cached = np.nonzero(cached)[0]
        for r in rows_cached:
            entry = self.cache.entries[int(tracks.ids[r])]
            k = len(entry.probabilities)
            modes = entry.retimed(t)
            traj[r, :k] = modes
            traj[r, k:] = modes[:1]
            probs[r, :k] = entry.probabilities
            source[r] = PredictionSource.CACHED
        rows_fresh = np.nonzero(fresh)[0]
        if rows_fresh.size:
            hist = self.tracker.history(tracks.ids)
            states, valid = history_states(
                tracks, hist.t, hist.x, hist.y, hist.yaw, hist.speed, hist.valid
            )
            out = self.predictor.predict(tracks, states, valid, rows_fresh, t)  # type: ignore[union-attr]
            traj[rows_fresh] = out.trajectories
            probs[rows_fresh] = out.probabilities
            source[rows_fresh] = PredictionSource.FRESH
            for k, r in enumerate(rows_fresh):
                self.cache.store(
                    int(tracks.ids[r]),
                    CachedForecast(
                        out.trajectories[k], out.probabilities[k], t, out.dt, PredictionSource.FRESH
                    ),
                )
        self.cache.age_and_evict(tracks.ids)
        for r in rows_fresh:
            self.cache.entries[int(tracks.ids[r])].age = 0
        counts = {
            "fresh": int(fresh.sum()),
            "cached": int(cached.sum()),
            "linear": int(linear.sum()),
            "stationary": int(still.sum()),
            "divergent": int(divergent.sum()),
        }
        return Forecast(tracks.ids.copy(), traj, probs, source, t), counts

    def _risk(self, tracks: Tracks, accepted: list[FeatureMessage]) -> np.ndarray:
        cav = [m for m in accepted if m.kind == AgentKind.CAV]
        cav_xy = np.array([m.pose[:2, 3] for m in cav]).reshape(-1, 2)
        pos = tracks.boxes[:, :2].astype(np.float64)
        vel = tracks.velocities[:, :2].astype(np.float64)
        # A CAV's own track: the track nearest its pose within 2 m.
        self_cav = np.full(len(tracks), -1)
        cav_vel = np.zeros((len(cav), 2))
        for j, xy in enumerate(cav_xy):
            if len(tracks):
                d = np.hypot(*(pos - xy).T)
                i = int(np.argmin(d))
                if d[i] < 2.0:
                    self_cav[i] = j
                    cav_vel[j] = vel[i]
        blind = np.zeros(len(tracks), dtype=bool)
        if self._rsu_conf is not None:
            grid = self.perception.config.grid
            col = np.floor((pos[:, 0] + grid.half_extent) / grid.out_cell).astype(int)
            row = np.floor((pos[:, 1] + grid.half_extent) / grid.out_cell).astype(int)
            ok = (col >= 0) & (col < grid.out_size) & (row >= 0) & (row < grid.out_size)
            blind[ok] = self._rsu_conf[row[ok], col[ok]] < self.rsu_blind_threshold
        return risk_scores(pos, vel, cav_xy, cav_vel, self_cav, blind)

    def _track_scores(self, tracks: Tracks, detections: Detections) -> np.ndarray:
        """Existence probability: the score of the nearest detection this update."""
        if len(tracks) == 0 or len(detections) == 0:
            return np.full(len(tracks), 0.5, np.float32)
        d = np.hypot(
            tracks.boxes[:, None, 0] - detections.boxes[None, :, 0],
            tracks.boxes[:, None, 1] - detections.boxes[None, :, 1],
        )
        nearest = d.argmin(axis=1)
        return np.where(d.min(axis=1) < 2.0, detections.scores[nearest], 0.5).astype(np.float32)
