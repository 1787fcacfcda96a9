"""``conductor profile``: time the edge's own stages on this machine and fit eq. 1.

Replays pre-encoded contributor messages of real simulator frames (as the paper's
offline profiler does) through the functions ``EdgePipeline.step`` runs, sweeping
each stage's drivers:

* filter (N, M_prev): decoding N messages, warping their PSMs onto the RSU grid and
  running the selector the edge runs (``selector``, the occlusion-aware blind-cell
  greedy by default) with M_prev tracks of the previous update as blockers;
* plan (orders, picks): the controller's K search reading the occlusion-aware order of
  the CAVs once per age limit it compares (``message_age.age_limited_orders``; 1, 4 and
  16 orders, each cut at 2, 8 or every eligible CAV's picks, as the deadline cuts them);
* fuse (K_cav): the streaming attention fusion of the RSU and K_cav decoded CAVs;
* detect: the detection head, NMS and the box refinement (a constant; timed with
  every contributor's boxes, the most it refines with);
* track (M): a batched tracker update with M tracks;
* predict (n fresh): MTR-lite on n tracks;
* overhead: what a whole measured ``EdgePipeline.step`` spends outside those stages
  (world-model serialization and the controller's bookkeeping).

Each stage gets a least-squares line with its R²; the result is a :class:`CostProfile`.
This lives in ``edge`` (not ``control``) because it times the edge's stages.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable, Sequence
from functools import partial

import numpy as np
import torch

from conductor.control.cost_model import PAPER_A10, CostProfile, LinearCost, fit_linear
from conductor.control.message_age import age_limited_orders
from conductor.control.policy import policy as policy_of
from conductor.control.selection import eligible, warped_confidence
from conductor.control.selectors import (
    SelectionContext,
    Selector,
    SelectorParams,
    make_selector,
)
from conductor.core.contracts import Detections, FeatureMessage, Frame
from conductor.edge.pipeline import EdgePipeline
from conductor.perception.codec import Decoded
from conductor.perception.model import WorldFusion
from conductor.prediction.predictor import LearnedPredictor, history_states
from conductor.tracking.tracker import BatchedTracker


def _ms(fn: Callable[[], object], repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def _filter(
    model: WorldFusion,
    msgs: Sequence[FeatureMessage],
    selector: Selector,
    blockers: np.ndarray,
    k: int,
    gate_m: float,
) -> np.ndarray:
    """What the pipeline's decode + filter stages do for ``msgs`` (RSU first)."""
    grid = model.config.grid
    decoded = [model.decode(m.payload) for m in msgs]
    rsu_pose = msgs[0].pose
    conf = warped_confidence(
        [d.confidence for d in decoded], [m.pose for m in msgs], rsu_pose, grid
    )
    xy = np.array([m.pose[:2, 3] - rsu_pose[:2, 3] for m in msgs[1:]]).reshape(-1, 2)

    def no_detect(_cavs: Sequence[int]) -> Detections:
        raise RuntimeError("the profiled selector must not need detections")

    ctx = SelectionContext(
        conf,
        xy,
        eligible(xy, gate_m),
        blockers,
        grid.half_extent,
        np.random.default_rng(0),
        no_detect,
    )
    return selector(ctx, k)


def _plan_samples(
    model: WorldFusion,
    msgs: Sequence[FeatureMessage],
    decoded: Sequence[Decoded],
    gate_m: float,
    orders: Sequence[int],
) -> tuple[list[list[int]], list[float]]:
    """([orders, picks], ms) of the K search on one frame's messages (RSU first) and
    their decoded maps: each order over every eligible CAV, cut at a few reaches."""
    rsu_pose = msgs[0].pose
    conf = warped_confidence(
        [d.confidence for d in decoded], [m.pose for m in msgs], rsu_pose, model.config.grid
    )
    xy = np.array([m.pose[:2, 3] - rsu_pose[:2, 3] for m in msgs[1:]]).reshape(-1, 2)
    ok = eligible(xy, gate_m)
    ages = np.zeros(len(msgs) - 1)
    params = SelectorParams()
    x, y = [], []
    for reach in sorted({min(2, len(ok)), min(8, len(ok)), len(ok)}):
        for n in orders:
            caps = (float("inf"),) * n
            search = partial(age_limited_orders, conf, ok, ages, caps, reach, params)
            x.append([n, sum(len(c.order) for _, c in search())])
            y.append(_ms(search))
    return x, y


@torch.inference_mode()
def profile_stages(
    model: WorldFusion,
    predictor: LearnedPredictor | None,
    frames: Sequence[Frame],
    selector: str = "occlusion",
    k_values: Sequence[int] = (0, 1, 2, 4, 8, 12, 16, 24),
    m_values: Sequence[int] = (5, 10, 20, 40, 60, 100),
    fresh_values: Sequence[int] = (1, 5, 10, 20, 40, 60),
    gate_m: float = 50.0,
    on_step: Callable[[str], None] | None = None,
    plan_orders: Sequence[int] = (1, 4, 16),
) -> CostProfile:
    choose = make_selector(selector)
    rng = np.random.default_rng(0)
    fuse_x, fuse_y, filt_x, filt_y, det_y, over_y = [], [], [], [], [], []
    plan_x: list[list[int]] = []
    plan_y: list[float] = []
    # Plans with the paper's costs (any profile will do): only its measured serialize
    # and bookkeeping time is used.
    step_pipe = EdgePipeline(model, predictor, PAPER_A10, policy_of("joint"))
    for frame in frames:
        msgs: list[FeatureMessage] = [model.message_of(s)[0] for s in frame.agents]
        rsu, cavs = msgs[0], msgs[1:]
        if not cavs:
            continue
        decoded = [model.decode(m.payload) for m in msgs]
        for k in k_values:
            idx = [0] + [1 + i % len(cavs) for i in range(k)]

            def fuse(idx=idx, decoded=decoded, msgs=msgs) -> torch.Tensor:
                return model.fuse_decoded(
                    [decoded[i] for i in idx], [msgs[i].pose for i in idx], msgs[0].pose
                )

            fuse_x.append([k])
            fuse_y.append(_ms(fuse))
        for n in sorted({2, len(msgs) // 2, len(msgs)}):
            sub = msgs[: max(n, 2)]
            for m_prev in (0, 30, 90):
                blockers = rng.uniform(-60, 60, (m_prev, 2))
                filt_x.append([len(sub), m_prev])
                filt_y.append(_ms(partial(_filter, model, sub, choose, blockers, 4, gate_m)))
        px, py = _plan_samples(model, msgs, decoded, gate_m, plan_orders)
        plan_x += px
        plan_y += py
        poses = [m.pose for m in msgs]
        fused = model.fuse_decoded(decoded, poses, rsu.pose)

        def detect(fused=fused, decoded=decoded, poses=poses, rsu=rsu) -> Detections:
            found = model.detect(fused, rsu.pose, rsu.t_sense)
            return model.refined(found, decoded, poses)

        det_y.append(_ms(detect))
        over_y.append(_overhead_ms(step_pipe, msgs, frame.t))
        if on_step:
            on_step("fusion")
    track_x, track_y, tracker = _track_samples(m_values, rng)
    pred_x, pred_y = [], []
    if predictor is not None:
        tracks = tracker.output()
        hist = tracker.history(tracks.ids)
        states, valid = history_states(
            tracks, hist.t, hist.x, hist.y, hist.yaw, hist.speed, hist.valid
        )
        for n in fresh_values:
            rows = np.arange(min(n, len(tracks)))
            pred_x.append([len(rows)])
            pred_y.append(_ms(partial(predictor.predict, tracks, states, valid, rows, 0.0)))
        if on_step:
            on_step("prediction")
    return CostProfile(
        name="local",
        hardware=f"{platform.machine()} {platform.processor()}, torch threads "
        f"{torch.get_num_threads()}",
        filter=fit_linear(np.array(filt_x), np.array(filt_y)) if filt_y else LinearCost(0, (0, 0)),
        fuse=fit_linear(np.array(fuse_x), np.array(fuse_y)),
        detect=LinearCost(float(np.median(det_y)), (), float("nan"), len(det_y)),
        track=fit_linear(np.array(track_x), np.array(track_y)),
        predict=fit_linear(np.array(pred_x), np.array(pred_y)) if pred_y else LinearCost(0, (0,)),
        overhead=LinearCost(float(np.median(over_y)), (), float("nan"), len(over_y)),
        notes=f"fitted by conductor profile on simulator frames (filter with the {selector!r} "
        "selector; plan: the controller's K search over that many orders and picks)",
        plan=fit_linear(np.array(plan_x), np.array(plan_y)) if plan_y else LinearCost(0, (0, 0)),
    )


def _overhead_ms(pipe: EdgePipeline, msgs: list[FeatureMessage], t: float) -> float:
    """A whole measured step's time outside decode..predict (serialize + bookkeeping)."""
    t0 = time.perf_counter()
    result = pipe.step(msgs, now=t + 0.1)
    wall = (time.perf_counter() - t0) * 1e3
    tm = result.timings
    return wall - (tm.decode + tm.filter + tm.fuse + tm.detect + tm.track + tm.predict)


def _track_samples(
    m_values: Sequence[int], rng: np.random.Generator
) -> tuple[list[list[int]], list[float], BatchedTracker]:
    track_x, track_y = [], []
    tracker = BatchedTracker()
    for m in m_values:
        tracker = BatchedTracker()
        xy = rng.uniform(-60, 60, (m, 2))
        times = []
        for k in range(12):
            boxes = np.column_stack(
                [
                    xy + 0.1 * k,
                    np.full(m, 0.8),
                    np.full(m, 4.5),
                    np.full(m, 1.9),
                    np.full(m, 1.6),
                    np.zeros(m),
                ]
            )
            det = Detections(
                boxes.astype(np.float32), np.ones(m, np.float32), np.zeros(m, np.int8), 0.1 * k
            )
            t0 = time.perf_counter()
            tracker.update(det, 0.1 * (k + 1))
            times.append((time.perf_counter() - t0) * 1e3)
        track_x.append([m])
        track_y.append(float(np.median(times[4:])))
    return track_x, track_y, tracker
