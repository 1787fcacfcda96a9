"""``conductor eval detection``: fusion settings side by side on held-out frames.

Per frame every cooperating agent encodes its sweep into a message (the real codec);
the settings then differ only in what the edge fuses:

* ``rsu-only``: the RSU's message alone;
* ``rsu+all``: the RSU and every cooperating CAV;
* ``rsu+random-K``: the RSU and K CAVs drawn uniformly (seeded);
* ``rsu+selected-K``: the RSU and the K CAVs the edge's occlusion-aware selector picks
  (the blind-cell greedy on the warped PSMs, CAVs within the edge's 50 m gate): with
  ``rsu+all`` on the same frame, whether fusing more contributors than the selection
  costs accuracy (fusion) rather than time (staleness);
* ``rsu+all (no codec)``: every agent's full compressed map in fp32, no PSM mask
  (the cost of the message codec);
* ``late``: each agent detects on its own features, the edge merges the boxes in
  the locale frame with rotated NMS (the field's late fusion);
* ``late-wbf``: the same boxes merged by weighted box fusion across agents
  (:mod:`~conductor.perception.box_merge`);
* ``rsu+all refined`` and ``rsu+selected-K refined``: the fused map's boxes, each moved
  towards the fused agents' own boxes of the same object
  (:mod:`~conductor.perception.box_refine`); ``... refined +added``: also the agents'
  objects the fused map lacks (``refinements`` names other variants).

Only the detections inside the scored region count (``EvalConfig.crop_detections``):
the RSU's grid within the locale's radius, where the ground truth is.

Ground truth: in-locale objects inside the fusion canvas with at least
``min_points`` returns summed over all cooperating agents (the same set for every
setting); RSU-occluded = the line-of-sight flag, RSU-hidden = the point-count flag.
``occlusion_gain`` sets RSU + all against RSU only on both flags, with the largest
ratio any fusion could reach on each (1 / RSU-only recall).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from conductor.control.selection import DISTANCE_GATE_M, eligible, warped_confidence
from conductor.control.selectors import BlindCellSelector, SelectionContext
from conductor.core.contracts import Detections, Frame
from conductor.eval.detection import DetectionAccumulator
from conductor.perception import codec
from conductor.perception.box_merge import WBF_MIN_SCORE, merge_boxes
from conductor.perception.box_refine import ADD_RULE, RefineConfig, refine_boxes
from conductor.perception.grid import BevGrid
from conductor.perception.model import WorldFusion, uplinked_boxes
from conductor.sim.config import GeometryConfig


@dataclass(frozen=True)
class EvalConfig:
    random_k: int = 4
    min_points: int = 3
    seed: int = 0
    matched_precision: float = 0.9
    # CAV messages as old as this many frames (contributor delay, the RSU current);
    # the first ``delay_frames`` frames of each run only fill the history.
    delay_frames: int = 0
    # late-wbf's publish threshold on its fused (noisy-OR) scores; 0 keeps every cluster
    wbf_min_score: float = WBF_MIN_SCORE
    # Score only the detections inside the region the ground truth covers (the RSU's
    # grid and the locale's radius), as the field's benchmarks crop both to one range
    # (decisions/2026-12-25-eval-region.md). False: every box counts, so an agent's box
    # of a real object beyond the grid is a false positive (every figure before then).
    crop_detections: bool = True
    locale_radius_m: float = GeometryConfig().locale_radius


# The refinements ``eval detection`` reports: the default rule (moves the fused boxes,
# adds none), and ``--box-refine add`` (also the agents' objects the fused map lacks).
REFINEMENTS = {"refined": RefineConfig(), "refined +added": ADD_RULE}


def refined_bases(k: int) -> tuple[str, str]:
    """The fused settings whose boxes are also reported refined."""
    return ("rsu+all", f"rsu+selected-{k}")


def in_region(boxes: np.ndarray, half_extent: float, radius: float) -> np.ndarray:
    """Which boxes' centres lie inside the evaluated region: the RSU's grid (locale
    frame, RSU at the origin) and the locale's radius."""
    x, y = boxes[:, 0], boxes[:, 1]
    return (np.abs(x) < half_extent) & (np.abs(y) < half_extent) & (np.hypot(x, y) <= radius)


def ground_truth(
    frame: Frame, model: WorldFusion, min_points: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    gt = frame.gt
    h = model.config.grid.half_extent
    keep = (
        gt.in_locale
        & (gt.visible_points.sum(axis=1) >= min_points)
        & (np.abs(gt.boxes[:, 0]) < h)
        & (np.abs(gt.boxes[:, 1]) < h)
    )
    return gt.boxes[keep], gt.rsu_occluded[keep], gt.rsu_occluded_points[keep]


# Occlusion flags as ``DetectionAccumulator.summary`` names their recalls.
OCCLUSION_FLAGS = {"line of sight": "rsu_occluded_recall", "point count": "rsu_hidden_recall"}


def occlusion_gain(
    settings: dict[str, dict[str, float]], base: str = "rsu-only", fused: str = "rsu+all"
) -> list[dict[str, Any]]:
    """Recall of ``fused`` over ``base`` on each occlusion flag and operating point.

    One row per flag and operating point (each setting's own score threshold, and the
    matched-precision cut). ``ceiling`` is 1 / base recall: the largest ratio any
    fusion can reach, since recall is at most 1. ``ratio`` and ``ceiling`` are None
    where the base recall is 0 (the ratio is unbounded).
    """
    rows: list[dict[str, Any]] = []
    for flag, key in OCCLUSION_FLAGS.items():
        for point, suffix in (("own threshold", ""), ("matched precision", "_at_precision")):
            lo, hi = settings[base][key + suffix], settings[fused][key + suffix]
            defined = bool(np.isfinite(lo) and lo > 0)
            rows.append(
                {
                    "flag": flag,
                    "operating_point": point,
                    base: lo,
                    fused: hi,
                    "ratio": float(hi / lo) if defined else None,
                    "ceiling": float(1.0 / lo) if defined else None,
                }
            )
    return rows


def plot_pr_curves(curves: dict[str, dict[str, dict[str, list[float]]]], path) -> None:
    """Precision–recall per setting: centre match, IoU 0.5 and IoU 0.7 panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bases = (
        ("centre", "centre ≤ 1.5 m"),
        ("iou@0.5", "BEV IoU ≥ 0.5"),
        ("iou@0.7", "BEV IoU ≥ 0.7"),
    )
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), sharey=True)
    for ax, (basis, title) in zip(axes, bases, strict=True):
        for name, per_basis in curves.items():
            c = per_basis[basis]
            ax.plot(c["recall"], c["precision"], label=name)
        ax.set_title(title)
        ax.set_xlabel("recall")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("precision")
    axes[0].legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fused_detect(
    model: WorldFusion,
    decoded: list[codec.Decoded],
    poses: list[np.ndarray],
    idx: list[int],
    t_sense: float,
) -> Detections:
    feats = model.fuse_decoded([decoded[i] for i in idx], [poses[i] for i in idx], poses[0])
    return model.detect(feats, poses[0], t_sense)


def _no_scoring(cavs) -> Detections:
    raise NotImplementedError("the blind-cell selector scores no candidate sets")


def _selected(
    selector: BlindCellSelector,
    decoded: list[codec.Decoded],
    poses: list[np.ndarray],
    grid: BevGrid,
    k: int,
) -> np.ndarray:
    """The CAVs (indices into the CAV list) the edge's occlusion-aware selector picks."""
    conf = warped_confidence([d.confidence for d in decoded], poses, poses[0], grid)
    xy = np.array([p[:2, 3] - poses[0][:2, 3] for p in poses[1:]])
    ctx = SelectionContext(
        conf,
        xy,
        eligible(xy, DISTANCE_GATE_M),
        np.zeros((0, 2)),
        grid.half_extent,
        np.random.default_rng(0),
        _no_scoring,
    )
    return selector(ctx, k)


@torch.inference_mode()
def evaluate_detection(
    model: WorldFusion,
    frames: Iterable[Frame],
    cfg: EvalConfig = EvalConfig(),
    on_frame: Callable[[], None] | None = None,
    refinements: Mapping[str, RefineConfig] | None = None,
) -> dict[str, Any]:
    """Metrics per setting plus message sizes, over ``frames``.

    ``refinements``: suffix → :class:`RefineConfig`; each adds ``rsu+all <suffix>``
    and ``rsu+selected-K <suffix>`` (default: ``refined`` at the shipped config).
    """
    rng = np.random.default_rng(cfg.seed)
    k = cfg.random_k
    refine = dict(REFINEMENTS if refinements is None else refinements)
    settings = ["rsu-only", f"rsu+random-{k}", f"rsu+selected-{k}", "rsu+all"]
    settings += ["rsu+all (no codec)", "late", "late-wbf"]
    settings += [f"{base} {suffix}" for suffix in refine for base in refined_bases(k)]
    selector = BlindCellSelector()
    grid = model.config.grid
    acc = {s: DetectionAccumulator(matched_precision=cfg.matched_precision) for s in settings}
    sizes: list[int] = []
    n_frames = 0
    history: deque[tuple[Frame, list, list]] = deque(maxlen=cfg.delay_frames + 1)
    for frame in frames:
        messages, outs = [], []
        for scan in frame.agents:
            msg, out = model.message_of(scan)
            messages.append(msg)
            outs.append(out)
            sizes.append(len(msg.payload))
        if history and frame.t <= history[-1][0].t:  # a new run starts: its own history
            history.clear()
        history.append((frame, messages, outs))
        if len(history) <= cfg.delay_frames:
            continue
        if cfg.delay_frames:  # the RSU now, the CAVs as they were delay_frames ago
            _, old_messages, old_outs = history[0]
            messages, outs = messages[:1] + old_messages[1:], outs[:1] + old_outs[1:]
        n_frames += 1
        rsu_pose = messages[0].pose
        decoded = [model.decode(m.payload) for m in messages]
        poses = [m.pose for m in messages]
        n_cav = len(messages) - 1
        if n_cav == 0:
            pick = chosen = [0]
        else:
            pick = [0] + sorted((1 + rng.choice(n_cav, min(k, n_cav), replace=False)).tolist())
            chosen = [0, *sorted(1 + int(c) for c in _selected(selector, decoded, poses, grid, k))]

        results = {
            name: _fused_detect(model, decoded, poses, idx, frame.t)
            for name, idx in (
                ("rsu-only", [0]),
                (f"rsu+random-{k}", pick),
                (f"rsu+selected-{k}", chosen),
                ("rsu+all", list(range(len(messages)))),
            )
        }
        full = torch.stack([o.compressed for o in outs])
        ones = torch.ones(full.shape[0], *full.shape[2:])
        psm = torch.from_numpy(np.stack([o.psm().max(axis=0) for o in outs]))
        fused_full = model.fuse_maps(model.decompressor(full), ones, psm, poses, rsu_pose)
        results["rsu+all (no codec)"] = model.detect(fused_full, rsu_pose, frame.t)
        per_agent = [
            model.decode_heads(o.heads, p, frame.t) for o, p in zip(outs, poses, strict=True)
        ]
        results["late"] = merge_boxes(per_agent, model.config.nms_iou, frame.t, "nms")
        results["late-wbf"] = merge_boxes(
            per_agent, model.config.nms_iou, frame.t, "wbf", min_score=cfg.wbf_min_score
        )
        sent = uplinked_boxes(decoded, poses)  # the boxes each message carries
        ages = [frame.t - m.t_sense for m in messages]  # the CAVs' delay, if any
        for suffix, rcfg in refine.items():
            for base, idx in zip(refined_bases(k), (range(len(messages)), chosen), strict=True):
                results[f"{base} {suffix}"] = refine_boxes(
                    results[base], [sent[i] for i in idx], rcfg, [ages[i] for i in idx]
                )
        gt_boxes, gt_occ, gt_hidden = ground_truth(frame, model, cfg.min_points)
        for name, det in results.items():
            boxes, scores = det.boxes, det.scores
            if cfg.crop_detections:
                inside = in_region(boxes, grid.half_extent, cfg.locale_radius_m)
                boxes, scores = boxes[inside], scores[inside]
            acc[name].add(boxes, scores, gt_boxes, gt_occ, gt_hidden)
        if on_frame:
            on_frame()
    size = np.asarray(sizes, dtype=float)
    summaries = {name: a.summary() for name, a in acc.items()}
    curves = {
        name: {basis: a.pr_curve(basis) for basis in ("centre", "iou@0.5", "iou@0.7")}
        for name, a in acc.items()
    }
    return {
        "frames": n_frames,
        "settings": summaries,
        "pr_curves": curves,
        "occlusion_gain": occlusion_gain(summaries),
        "message_bytes": {
            "p50": float(np.percentile(size, 50)) if size.size else float("nan"),
            "p95": float(np.percentile(size, 95)) if size.size else float("nan"),
            "max": float(size.max()) if size.size else float("nan"),
        },
    }
