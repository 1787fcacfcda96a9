"""``conductor eval tracking``: the tracker on noisy ground truth or on the detector.

Each sequence is one traffic seed of a preset. Two detection sources:

* ``noisy-gt``: the in-locale ground truth boxes with Gaussian noise (position σ 0.2 m,
  yaw σ 3°, size σ 5 cm), each missed with probability 0.1, plus Poisson false
  positives (car-sized boxes placed uniformly in the locale disc); scored against
  every in-locale object.
* ``rsu-only`` / ``rsu+all``: the shipped perception on the simulated sweeps (every
  agent's real message, fused at the edge as it would be, detected, score ≥ the
  model's threshold); scored against the in-locale objects inside the fusion canvas
  with at least ``min_points`` returns summed over all cooperating agents (the
  detection evaluation's set, the same for both settings).

Metrics: CLEAR-MOT and IDF1 with a 2 m gate.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from conductor.core.contracts import Detections, Frame
from conductor.eval.mot_metrics import MotAccumulator
from conductor.perception.model import WorldFusion
from conductor.tracking.config import TrackerConfig
from conductor.tracking.tracker import BatchedTracker


@dataclass(frozen=True)
class DetectionNoise:
    pos_sd: float = 0.2
    yaw_sd: float = np.deg2rad(3.0)
    size_sd: float = 0.05
    miss_rate: float = 0.1
    false_positives_per_frame: float = 1.0
    radius: float = 70.0


def noisy_detections(frame: Frame, noise: DetectionNoise, rng: np.random.Generator) -> Detections:
    gt = frame.gt
    boxes = gt.boxes[gt.in_locale].astype(np.float64)
    keep = rng.uniform(size=len(boxes)) >= noise.miss_rate
    boxes = boxes[keep]
    boxes[:, :2] += rng.normal(0, noise.pos_sd, (len(boxes), 2))
    boxes[:, 3:6] = np.maximum(boxes[:, 3:6] + rng.normal(0, noise.size_sd, (len(boxes), 3)), 0.5)
    boxes[:, 6] += rng.normal(0, noise.yaw_sd, len(boxes))
    n_fp = int(rng.poisson(noise.false_positives_per_frame))
    r = noise.radius * np.sqrt(rng.uniform(size=n_fp))
    a = rng.uniform(-np.pi, np.pi, n_fp)
    fp = np.column_stack(
        [
            r * np.cos(a),
            r * np.sin(a),
            np.full(n_fp, 0.8),
            np.full(n_fp, 4.5),
            np.full(n_fp, 1.9),
            np.full(n_fp, 1.6),
            rng.uniform(-np.pi, np.pi, n_fp),
        ]
    )
    all_boxes = np.concatenate([boxes, fp]).astype(np.float32)
    return Detections(
        all_boxes,
        np.ones(len(all_boxes), np.float32),
        np.zeros(len(all_boxes), np.int8),
        frame.t,
    )


# A detection source: one frame -> its detections and the ground-truth mask to score.
Source = Callable[[Frame], tuple[Detections, np.ndarray]]


def noisy_source(noise: DetectionNoise, seed: int) -> Source:
    """Noisy ground truth, scored against every in-locale object."""
    rng = np.random.default_rng(seed)
    return lambda frame: (noisy_detections(frame, noise, rng), frame.gt.in_locale)


def detector_source(model: WorldFusion, setting: str, min_points: int = 3) -> Source:
    """The shipped perception on the frame's sweeps: ``setting`` "rsu-only" or "rsu+all"."""
    if setting not in DETECTOR_SETTINGS:
        raise ValueError(f"unknown detector setting {setting!r}: one of {DETECTOR_SETTINGS}")
    h = model.config.grid.half_extent

    def source(frame: Frame) -> tuple[Detections, np.ndarray]:
        messages = [model.message_of(scan)[0] for scan in frame.agents]
        if setting == "rsu-only":
            messages = messages[:1]
        det = model.perceive(messages, frame.t)
        gt = frame.gt
        scored = (
            gt.in_locale
            & (gt.visible_points.sum(axis=1) >= min_points)
            & (np.abs(gt.boxes[:, 0]) < h)
            & (np.abs(gt.boxes[:, 1]) < h)
        )
        return det, scored

    return source


DETECTOR_SETTINGS = ("rsu-only", "rsu+all")


def evaluate_sequence(
    frames: Iterable[Frame],
    source: Source,
    config: TrackerConfig | None = None,
    gate: float = 2.0,
    on_frame: Callable[[], None] | None = None,
) -> dict[str, float]:
    tracker = BatchedTracker(config)
    acc = MotAccumulator(gate=gate)
    update_ms = []
    live_tracks = []
    for frame in frames:
        detections, m = source(frame)
        tracks = tracker.update(detections, frame.t)
        update_ms.append(tracker.stats.update_ms)
        live_tracks.append(tracker.stats.tracks)
        gt = frame.gt
        acc.update(gt.ids[m], gt.boxes[m, :2], tracks.ids, tracks.boxes[:, :2])
        if on_frame:
            on_frame()
    out = acc.summary()
    out["update_ms_mean"] = float(np.mean(update_ms)) if update_ms else float("nan")
    out["tracks_mean"] = float(np.mean(live_tracks)) if live_tracks else float("nan")
    return out
