"""``conductor profile``: measure each edge stage on this machine and fit eq. 1.

Replays pre-encoded contributor messages of real simulator frames (as the paper's
offline profiler does) through the edge stages, sweeping the drivers: N for the
filter, K_cav for fusion, M for tracking, the number of fresh predictions for MTR;
detection and serialization are constants plus noise. Each stage gets a least-
squares line with its R²; the result is a :class:`CostProfile` file.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable, Sequence

import numpy as np
import torch

from conductor.control.cost_model import CostProfile, LinearCost, fit_linear
from conductor.control.selection import occlusion_scores, warped_confidence
from conductor.core.contracts import Detections, FeatureMessage, Frame
from conductor.perception import codec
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


@torch.no_grad()
def profile_stages(
    model: WorldFusion,
    predictor: LearnedPredictor | None,
    frames: Sequence[Frame],
    k_values: Sequence[int] = (0, 1, 2, 4, 8, 12, 16, 24),
    m_values: Sequence[int] = (5, 10, 20, 40, 60, 100),
    fresh_values: Sequence[int] = (1, 5, 10, 20, 40, 60),
    on_step: Callable[[str], None] | None = None,
) -> CostProfile:
    fuse_x, fuse_y, filt_x, filt_y, det_y = [], [], [], [], []
    for frame in frames:
        msgs: list[FeatureMessage] = [
            model.message(s.agent.agent_id, s.agent.kind, s.cloud, s.agent.pose)[0]
            for s in frame.agents
        ]
        rsu, cavs = msgs[0], msgs[1:]
        if not cavs:
            continue
        for k in k_values:
            chosen = [rsu] + [cavs[i % len(cavs)] for i in range(k)]

            def fuse(chosen: list[FeatureMessage] = chosen) -> torch.Tensor:
                return model.fuse(chosen)

            fuse_x.append([k])
            fuse_y.append(_ms(fuse))
        for n in sorted({2, len(msgs) // 2, len(msgs)}):
            sub = msgs[: max(n, 2)]

            def filt(sub: list[FeatureMessage] = sub) -> np.ndarray:
                dec = [codec.decode(m.payload) for m in sub]
                conf = warped_confidence(
                    [d.psm for d in dec], [m.pose for m in sub], sub[0].pose, model.config.grid
                )
                return occlusion_scores(conf[1:], conf[0])

            filt_x.append([len(sub), 0.0])
            filt_y.append(_ms(filt))
        fused = model.fuse(msgs)
        det_y.append(_ms(lambda fused=fused, rsu=rsu: model.detect(fused, rsu.pose, rsu.t_sense)))
        if on_step:
            on_step("fusion")
    track_x, track_y = [], []
    rng = np.random.default_rng(0)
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
            pred_y.append(
                _ms(lambda rows=rows: predictor.predict(tracks, states, valid, rows, 0.0))
            )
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
        overhead=LinearCost(1.0),
        notes="fitted by conductor profile on simulator frames",
    )
