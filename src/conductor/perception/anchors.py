"""Anchors on the feature grid, target assignment, and box encoding/decoding.

Two anchors per feature cell (yaw 0 and 90°), sized like the simulator's mean car.
Targets: positive where the rotated BEV IoU with a ground-truth box exceeds 0.6 (and
the best anchor of every box), negative below 0.45 (OpenCOOD's thresholds).
Residuals follow PointPillars/SECOND: centre offsets over the anchor diagonal, log
size ratios, yaw difference (regressed as sin of the difference) plus a two-bin
direction classifier with a π/4 offset, so decoded headings span the full circle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from conductor.core.geometry import bev_iou, wrap_angle
from conductor.perception.grid import BevGrid

DIR_OFFSET = np.pi / 4


@dataclass(frozen=True)
class AnchorConfig:
    length: float = 4.6
    width: float = 1.9
    height: float = 1.6
    z: float = 0.8  # box centre above ground
    yaws: tuple[float, ...] = (0.0, np.pi / 2)
    pos_iou: float = 0.6
    neg_iou: float = 0.45


def make_anchors(grid: BevGrid, cfg: AnchorConfig) -> np.ndarray:
    """(A, H, W, 7) float32 anchors in the agent's ground-aligned frame."""
    xs, ys = grid.out_centres()
    out = np.zeros((len(cfg.yaws), grid.out_size, grid.out_size, 7), np.float32)
    for a, yaw in enumerate(cfg.yaws):
        out[a, ..., 0] = xs
        out[a, ..., 1] = ys
        out[a, ..., 2] = cfg.z
        out[a, ..., 3:6] = (cfg.length, cfg.width, cfg.height)
        out[a, ..., 6] = yaw
    return out


@dataclass(frozen=True)
class Targets:
    """Per anchor (A, H, W): labels 1 pos / 0 neg / -1 ignore; reg (A, H, W, 7);
    direction bin (A, H, W); class (A, H, W)."""

    labels: np.ndarray
    reg: np.ndarray
    direction: np.ndarray
    classes: np.ndarray


def direction_bin(yaw: np.ndarray) -> np.ndarray:
    """0 or 1: which half-turn (offset by π/4) a heading falls in."""
    return (np.mod(np.asarray(yaw) - DIR_OFFSET, 2 * np.pi) >= np.pi).astype(np.int64)


def encode(boxes: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Residuals of (N, 7) boxes against (N, 7) anchors."""
    diag = np.hypot(anchors[:, 3], anchors[:, 4])
    out = np.empty_like(boxes, dtype=np.float32)
    out[:, 0] = (boxes[:, 0] - anchors[:, 0]) / diag
    out[:, 1] = (boxes[:, 1] - anchors[:, 1]) / diag
    out[:, 2] = (boxes[:, 2] - anchors[:, 2]) / anchors[:, 5]
    out[:, 3:6] = np.log(np.maximum(boxes[:, 3:6], 1e-3) / anchors[:, 3:6])
    out[:, 6] = boxes[:, 6] - anchors[:, 6]
    return out


def decode(residuals: np.ndarray, anchors: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Boxes from (N, 7) residuals, anchors and (N,) direction bins."""
    diag = np.hypot(anchors[:, 3], anchors[:, 4])
    out = np.empty_like(anchors, dtype=np.float32)
    out[:, 0] = residuals[:, 0] * diag + anchors[:, 0]
    out[:, 1] = residuals[:, 1] * diag + anchors[:, 1]
    out[:, 2] = residuals[:, 2] * anchors[:, 5] + anchors[:, 2]
    out[:, 3:6] = np.exp(np.clip(residuals[:, 3:6], -3.0, 3.0)) * anchors[:, 3:6]
    yaw = residuals[:, 6] + anchors[:, 6]
    # Keep the regressed axis, take the half-turn from the direction classifier.
    base = np.mod(yaw - DIR_OFFSET, np.pi) + DIR_OFFSET
    out[:, 6] = wrap_angle(base + np.pi * direction)
    return out


def assign(
    anchors: np.ndarray, gt_boxes: np.ndarray, gt_classes: np.ndarray, cfg: AnchorConfig
) -> Targets:
    """Targets of one sample: anchors (A, H, W, 7), ground truth in the same frame."""
    shape = anchors.shape[:3]
    flat = anchors.reshape(-1, 7)
    labels = np.zeros(flat.shape[0], np.int64)
    reg = np.zeros((flat.shape[0], 7), np.float32)
    direction = np.zeros(flat.shape[0], np.int64)
    classes = np.zeros(flat.shape[0], np.int64)
    if len(gt_boxes):
        iou = bev_iou(flat, gt_boxes.astype(np.float32))  # (N_anchor, G)
        best_gt = iou.argmax(axis=1)
        best_iou = iou[np.arange(len(flat)), best_gt]
        labels[(best_iou >= cfg.neg_iou) & (best_iou < cfg.pos_iou)] = -1
        pos = best_iou >= cfg.pos_iou
        # Every box keeps its best anchor, even below the threshold (trucks, vans).
        best_anchor = iou.argmax(axis=0)
        has = iou[best_anchor, np.arange(len(gt_boxes))] > 0
        pos[best_anchor[has]] = True
        best_gt[best_anchor[has]] = np.arange(len(gt_boxes))[has]
        labels[pos] = 1
        idx = np.nonzero(pos)[0]
        matched = gt_boxes[best_gt[idx]]
        reg[idx] = encode(matched, flat[idx])
        direction[idx] = direction_bin(matched[:, 6])
        classes[idx] = gt_classes[best_gt[idx]]
    return Targets(
        labels.reshape(shape),
        reg.reshape(shape + (7,)),
        direction.reshape(shape),
        classes.reshape(shape),
    )
