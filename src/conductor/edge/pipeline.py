"""EdgePipeline: one update of the edge service — the single place stages are composed.

``step(messages, now)`` reads like Fig. 2 of the paper: decode the contributors'
messages (rejecting bad ones), filter (choose K*_cav and the CAVs), fuse in the RSU
frame, detect, track, predict (fresh / cached / linear / stationary under the
budget), serialize the world model. It returns the world model, its bytes, the
per-stage timings and the controller's decision.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from conductor.control.controller import Controller, ControllerConfig, Plan
from conductor.control.cost_model import CostProfile
from conductor.control.deadline import RecipientSpeeds, aoi_bound_ms
from conductor.control.message_age import age_caps, age_limited_orders, message_ages_ms
from conductor.control.policy import PolicyConfig
from conductor.control.prediction_cache import CachedForecast, PredictionCache
from conductor.control.risk import risk_scores
from conductor.control.selection import (
    DISTANCE_GATE_M,
    eligible,
    warped_confidence,
)
from conductor.control.selectors import SelectionContext, Selector, SelectorParams, make_selector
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
from conductor.edge import wire
from conductor.edge.admission import Admission, AdmissionConfig, NoAnchorError
from conductor.edge.timer import Load, Slowdown, StageTimer, Timing, make_timer
from conductor.perception import codec
from conductor.perception.model import WorldFusion
from conductor.prediction import simple
from conductor.prediction.predictor import LearnedPredictor, history_states
from conductor.tracking.tracker import BatchedTracker

MODES = 6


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
    # The adaptive-K plan's track estimates for the chosen K_cav (NaN without a plan):
    # the one it planned with, the paper's ρ̄K form and the union form (before slack).
    m_hat: float = float("nan")
    m_hat_paper: float = float("nan")
    m_hat_union: float = float("nan")
    objects: int = 0  # new objects the chosen CAVs bring into the RSU's blind cells
    deadline_ms: float = float("nan")  # D_t the controller planned this update with
    bound_ms: float = float("nan")  # Z: the tightest recipient's AoI bound
    cost_error: float = float("nan")  # the stage model's relative error on this update
    # The CAVs the selector chose this update (selective uplink: asked for full features
    # next cycle); equal to selected_ids[1:] unless some chosen CAV sent only its PSM.
    requested_ids: tuple[int, ...] = ()
    # ms the oldest fused message sensed before the anchor: the age the fused CAVs add
    # to the AoI (control.message_age; 0 in a synchronised world)
    age_ms: float = 0.0


@dataclass(frozen=True)
class StepResult:
    world: WorldModel
    payload: bytes
    timings: StageTimings
    decision: Decision
    detections: Detections  # the fused detections this update (before tracking)


def within_range(
    detections: Detections, pose: np.ndarray, reach_m: tuple[float, float]
) -> Detections:
    """The detections whose centre lies within (±x, ±y) m of ``pose``'s position, in the
    frame of its heading (x along it)."""
    if not len(detections):
        return detections
    yaw = float(np.arctan2(pose[1, 0], pose[0, 0]))
    d = detections.boxes[:, :2].astype(np.float64) - pose[:2, 3]
    c, s = np.cos(yaw), np.sin(yaw)
    along, across = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    keep = (np.abs(along) <= reach_m[0]) & (np.abs(across) <= reach_m[1])
    if keep.all():
        return detections
    return Detections(
        detections.boxes[keep], detections.scores[keep], detections.labels[keep],
        detections.t_sense,
    )  # fmt: skip


@dataclass
class EdgePipeline:
    """One edge service. ``selector`` replaces the policy's built-in selector (the
    evaluation injects the ground-truth oracle this way); ``timing`` picks the stage
    timer: "measured" reads ``clock``, "modelled" evaluates ``profile`` at each
    update's actual N, K_cav, M and fresh count (the offline profiler's replay)."""

    perception: WorldFusion
    predictor: LearnedPredictor | None
    profile: CostProfile
    policy: PolicyConfig
    controller_config: ControllerConfig = field(default_factory=ControllerConfig)
    clock: Clock = field(default_factory=WallClock)
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    distance_gate_m: float = DISTANCE_GATE_M
    selector_params: SelectorParams = field(default_factory=SelectorParams)
    selector: Selector | None = None
    admission_config: AdmissionConfig = field(default_factory=AdmissionConfig)
    timing: Timing = "measured"
    wire_format: wire.WireFormat = field(default_factory=wire.WireFormat)
    slowdown: Slowdown | None = None  # a simulated co-tenant (modelled times only)
    # keep only the fused detections within (±x, ±y) m of the anchor, in its heading's
    # frame, before tracking: a per-vehicle canvas's range filter (the authors' vehicle
    # side keeps ±140.8 × ±38.4 m); None: every detection (the RSU-anchored edge)
    detection_range_m: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        self.controller = Controller(self.profile, self.controller_config)
        self.tracker = BatchedTracker(clock=self.clock)
        self.cache = PredictionCache()
        self.timer: StageTimer = make_timer(self.timing, self.profile, self.clock, self.slowdown)
        if self.selector is None:
            self.selector = make_selector(self.policy.selector, self.selector_params)
        self.admission = Admission(self.admission_config)
        self.sequence = 0
        self._rsu_conf: np.ndarray | None = None
        self._prev_track_xy = np.zeros((0, 2))  # blockers for the shadow selector
        self._plan: Plan | None = None  # this update's adaptive-K plan
        self.speeds = RecipientSpeeds()  # each CAV's speed from its uplinked poses

    # ------------------------------------------------------------------ the update
    @property
    def rejected(self) -> Counter:
        """Rejected messages by reason (see :mod:`conductor.edge.admission`)."""
        return self.admission.rejected

    @property
    def rsu_id(self) -> int:
        return self.admission.config.rsu_id

    def step(
        self,
        messages: Sequence[FeatureMessage],
        now: float,
        fusable: Collection[int] | None = None,
    ) -> StepResult:
        """One update from this cycle's messages at cycle clock ``now``. Raises
        NoAnchorError (or TimeOrderError for a bad clock) before changing any state.

        ``fusable``: the CAV ids whose message carries features (selective uplink: the
        others sent PSM + pose only); the selector still chooses among every CAV and the
        world model asks the chosen ones for features next cycle; when a chosen CAV sent
        only its PSM, this update fuses the selector's choice among the fusable CAVs
        (see ``_filter``). None: every message is fusable."""
        with torch.inference_mode():
            return self._step(messages, now, fusable)

    def _step(
        self, messages: Sequence[FeatureMessage], now: float, fusable: Collection[int] | None
    ) -> StepResult:
        timer = self.timer
        timer.begin()
        admitted = self.admission.admit(messages, now, self.perception.decode)
        decoded, accepted = admitted.decoded, admitted.messages
        self._observe_recipients(accepted, now)
        timer.lap("decode")
        deadline_ms = self.controller.deadline_ms
        selected, to_ask, plan_ms, budget_ms = self._filter(
            decoded, accepted, fusable, admitted.anchor_absent
        )
        selected = self.admission.verify_poses(admitted, selected, self.perception.config.grid)
        if admitted.anchor_absent and len(selected) == 1:
            # only the RSU's empty stand-in: there is nothing to publish (the selector's
            # draw of this cycle is spent; nothing else has changed)
            raise NoAnchorError("no RSU message and no CAV to fuse without it this cycle")
        requested = tuple(int(accepted[i].agent_id) for i in to_ask)
        timer.lap("filter")
        fused = self._fuse(decoded, accepted, selected)
        timer.lap("fuse")
        t_represent = min(accepted[i].t_sense for i in selected)
        age_ms = max(0.0, (accepted[0].t_sense - t_represent) * 1e3)
        detections = self.perception.detect(fused, accepted[0].pose, t_represent)
        detections = self.perception.refined(
            detections,
            [decoded[i] for i in selected],
            [accepted[i].pose for i in selected],
            [accepted[i].t_sense for i in selected],
        )
        if self.detection_range_m is not None:
            detections = within_range(detections, accepted[0].pose, self.detection_range_m)
        timer.lap("detect")
        tracks = self.tracker.update(detections, t_represent)
        timer.lap("track")
        self.admission.commit(t_represent)
        self._prev_track_xy = tracks.boxes[:, :2].astype(np.float64)
        load = Load(
            len(accepted), self.controller.m_prev, len(selected) - 1, len(tracks),
            orders=self.controller.orders, picks=self.controller.picks,
        )  # fmt: skip
        pre_ms = timer.pre_prediction_ms(load)
        forecast, counts = self._predict(tracks, t_represent, pre_ms, accepted, age_ms)
        timer.lap("predict")
        ids = tuple(int(accepted[i].agent_id) for i in selected)
        t_publish = max(float(now), t_represent)
        fused_ids = np.array(ids, np.int64)
        asked = np.array(requested, np.int64)
        world = WorldModel(t_represent, t_publish, tracks, forecast, load.k_cav, fused_ids, asked)
        # the existence probabilities are the tracks' own confidences (Tracks.scores)
        payload = wire.serialize(world, self.sequence, None, self.wire_format)
        timer.lap("serialize")
        self.sequence += 1
        timings = timer.timings(replace(load, fresh=counts["fresh"]))
        self.controller.observe_update(
            load.k_cav, len(tracks), counts, timings, plan_ms, pre_ms, load.n_agents
        )
        rejected = len(messages) - len(accepted)
        ctl = self.controller
        decision = Decision(
            load.k_cav, ids, plan_ms, budget_ms, **counts, rejected=rejected,
            deadline_ms=deadline_ms, bound_ms=ctl.network.bound_ms,
            cost_error=ctl.last_cost_error, requested_ids=requested, age_ms=age_ms,
        )  # fmt: skip
        if (plan := self._plan) is not None:
            decision = replace(
                decision,
                m_hat=plan.m_hat,
                m_hat_paper=plan.m_hat_paper,
                m_hat_union=plan.m_hat_union,
                objects=plan.objects,
            )
        return StepResult(world, payload, timings, decision, detections)

    def step_merged(
        self, detections: Detections, now: float, merged_ids: Sequence[int]
    ) -> StepResult:
        """Late fusion's update: ``detections`` are the own boxes of the contributors
        ``merged_ids`` (at least one) merged at the object level, which replaces
        decode, filter, fuse and detect; tracking,
        this policy's prediction and serialization are the same as :meth:`step`'s. The
        timings hold only the stages that ran (modelled: the profile's track, predict,
        serialize and overhead terms at this update's load). Raises TimeOrderError
        for detections older than the last update's."""
        with torch.inference_mode():
            timer = self.timer
            timer.begin()
            t = float(detections.t_sense)
            tracks = self.tracker.update(detections, t)
            timer.lap("track")
            ids = np.array(merged_ids, np.int64)
            k = len(ids) - 1
            load = Load(len(ids), self.controller.m_prev, k, len(tracks))
            forecast, counts = self._predict(tracks, t, timer.pre_prediction_ms(load), [])
            timer.lap("predict")
            world = WorldModel(t, max(float(now), t), tracks, forecast, k, ids)
            payload = wire.serialize(world, self.sequence, None, self.wire_format)
            timer.lap("serialize")
            self.sequence += 1
            ran = timer.timings(replace(load, fresh=counts["fresh"]))
            timings = replace(ran, filter=0.0, decode=0.0, fuse=0.0, detect=0.0)
            decision = Decision(
                k, tuple(int(i) for i in ids), 0.0, 0.0, **counts, rejected=0, requested_ids=()
            )
            return StepResult(world, payload, timings, decision, detections)

    def _observe_recipients(self, accepted: list[FeatureMessage], now: float) -> None:
        """The fastest CAV's speed sets the AoI bound Z the controller plans against."""
        for m in accepted[1:]:
            self.speeds.observe(int(m.agent_id), float(m.t_sense), m.pose[:2, 3])
        self.speeds.forget_before(now - 2.0)
        self.controller.observe_bound(aoi_bound_ms(self.speeds.fastest()))

    # ------------------------------------------------------------------ stages
    def _filter(
        self,
        decoded: list[codec.Decoded],
        accepted: list[FeatureMessage],
        fusable: Collection[int] | None = None,
        anchor_absent: bool = False,
    ) -> tuple[list[int], list[int], float, float]:
        """Indices into ``accepted`` to fuse (RSU first), the CAVs to ask for features
        next cycle, the estimated cost and the budget.

        With ``fusable`` (selective uplink), a chosen CAV that sent only its PSM cannot
        be fused this update: the selector then also chooses among the fusable CAVs
        alone, this update fuses that choice, and both choices are asked for features
        (so the fused set follows the selector without waiting the uplink's lag)."""
        n_cav = len(accepted) - 1
        policy = self.policy
        plan_ms = budget_ms = float("nan")
        self._plan = None
        self.controller.orders = self.controller.picks = 0  # set again if this update plans
        rsu_pose = accepted[0].pose
        grid = self.perception.config.grid
        fuse_all = policy.selector == "all" and (not policy.adaptive_k)
        warp_from = decoded[:1] if fuse_all else decoded  # "all" needs only the RSU's map
        conf = warped_confidence(
            [d.confidence for d in warp_from], [m.pose for m in accepted[: len(warp_from)]],
            rsu_pose, grid,
        )  # fmt: skip
        self._rsu_conf = conf[0]
        # Every selector but "all" picks among the same candidates, the CAVs within the
        # distance gate, so random, the oracle and the scored ones compare at one K_cav.
        xy = np.array([m.pose[:2, 3] - rsu_pose[:2, 3] for m in accepted[1:]]).reshape(-1, 2)
        ok = eligible(xy, self.distance_gate_m)
        if policy.adaptive_k:
            ctl = self.controller
            ages = message_ages_ms(accepted)
            caps = (
                age_caps(ages[ok], ctl.deadline_ms, ctl.config.age_caps)
                if ctl.config.prices_age
                else (float("inf"),)
            )
            reach = ctl.affordable_k(len(accepted), n_cav)  # the order needs no more picks
            orders = age_limited_orders(conf, ok, ages, caps, reach, self.selector_params)
            plan = self._plan = ctl.plan_orders(len(accepted), n_cav, orders, ages)
            ok = ok & (ages <= plan.age_cap_ms)
            # without the RSU's map the update is only worth what the CAVs bring
            k = max(plan.k_cav, 1) if anchor_absent else plan.k_cav
            plan_ms, budget_ms = plan.estimated_ms, plan.budget_ms
        elif policy.selector == "all":
            k = n_cav
        else:
            k = min(policy.fixed_k, n_cav)
        can_fuse = np.array([fusable is None or m.agent_id in fusable for m in accepted[1:]], bool)
        if fuse_all:
            cavs = list(range(1, len(accepted)))
            return [0, *(i for i in cavs if can_fuse[i - 1])], cavs, plan_ms, budget_ms
        if k == 0 or n_cav == 0:
            return [0], [], plan_ms, budget_ms

        def detect(cavs: Sequence[int]) -> Detections:
            idx = [0, *(int(c) + 1 for c in cavs)]
            return self.perception.detect(self._fuse(decoded, accepted, idx), rsu_pose, 0.0)

        ctx = SelectionContext(
            conf,
            xy,
            ok,
            self._prev_track_xy - rsu_pose[:2, 3],
            grid.half_extent,
            self.rng,
            detect,
        )
        chosen = sorted(int(c) for c in self.selector(ctx, k))  # type: ignore[misc]
        fuse = chosen
        if not can_fuse[chosen].all():
            ok_now = ok & can_fuse
            picked = self.selector(replace(ctx, ok=ok_now), k) if ok_now.any() else []  # type: ignore[misc]  # noqa: E501
            fuse = sorted(int(c) for c in picked)
        asked = sorted(set(chosen) | set(fuse))
        return [0, *(c + 1 for c in fuse)], [c + 1 for c in asked], plan_ms, budget_ms

    def _fuse(
        self, decoded: list[codec.Decoded], accepted: list[FeatureMessage], idx: Sequence[int]
    ):
        return self.perception.fuse_decoded(
            [decoded[i] for i in idx], [accepted[i].pose for i in idx], accepted[0].pose
        )

    def _predict(
        self,
        tracks: Tracks,
        t: float,
        measured_ms: float,
        accepted: list[FeatureMessage],
        age_ms: float = 0.0,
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
            fresh = self.controller.schedule(divergent, risk, measured_ms, age_ms)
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
            entry = self.cache.get(int(tracks.ids[r]))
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
        self.cache.age_and_evict(tracks.ids, refreshed=tracks.ids[rows_fresh])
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
            blind[ok] = self._rsu_conf[row[ok], col[ok]] < self.selector_params.rsu_blind_threshold
        return risk_scores(pos, vel, cav_xy, cav_vel, self_cav, blind)
