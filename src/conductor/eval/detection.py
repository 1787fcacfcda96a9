"""Detection metrics: AP at rotated BEV IoU thresholds, centre-distance recall/precision.

AP ranks all detections of the evaluated set *globally* by score (not per frame),
matches each greedily to the unmatched ground-truth box of highest IoU in its frame,
and integrates the all-point (VOC 2010) precision envelope. Recall and precision
use a 1.5 m centre-distance match (under one car width), as the paper does, which
also gives RSU-occluded recall on the objects flagged RSU-occluded (line of sight) and
RSU-hidden recall on those with no RSU return (the point-count flag).

Settings differ in how many low-score boxes they keep (late fusion unions every
agent's boxes), so recall at each setting's own score threshold compares different
operating points. ``summary()`` therefore also reports recall, RSU-occluded and
RSU-hidden recall *at matched precision*: detections ranked globally by score,
matched greedily to the nearest free ground truth within 1.5 m, cut at the lowest
score that keeps precision ≥ ``matched_precision``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from conductor.core.geometry import bev_iou

IOU_THRESHOLDS = (0.3, 0.5, 0.7)


@dataclass
class DetectionAccumulator:
    """Collects per-frame detections and ground truth; ``summary()`` gives the metrics."""

    match_distance: float = 1.5
    matched_precision: float = 0.9
    _scores: dict[float, list[np.ndarray]] = field(default_factory=dict)
    _tp: dict[float, list[np.ndarray]] = field(default_factory=dict)
    n_gt: int = 0
    n_det: int = 0
    matched_gt: int = 0
    matched_det: int = 0
    n_occluded: int = 0
    matched_occluded: int = 0
    n_hidden: int = 0
    matched_hidden: int = 0
    _ranked: list[np.ndarray] = field(default_factory=list)  # (D, 4): score, tp, occ, hidden

    def add(
        self,
        det_boxes: np.ndarray,
        det_scores: np.ndarray,
        gt_boxes: np.ndarray,
        gt_occluded: np.ndarray,
        gt_hidden: np.ndarray | None = None,
    ) -> None:
        """gt_occluded: the line-of-sight flag; gt_hidden: the point-count flag (optional)."""
        hidden = np.zeros(len(gt_boxes), bool) if gt_hidden is None else gt_hidden
        self.n_gt += len(gt_boxes)
        self.n_det += len(det_boxes)
        self.n_occluded += int(gt_occluded.sum())
        self.n_hidden += int(hidden.sum())
        iou = bev_iou(det_boxes, gt_boxes) if len(det_boxes) and len(gt_boxes) else None
        order = np.argsort(-det_scores, kind="stable")
        for thr in IOU_THRESHOLDS:
            tp = np.zeros(len(det_boxes), dtype=bool)
            if iou is not None:
                taken = np.zeros(len(gt_boxes), dtype=bool)
                for d in order:
                    cand = np.where(taken, -1.0, iou[d])
                    g = int(np.argmax(cand))
                    if cand[g] >= thr:
                        taken[g] = True
                        tp[d] = True
            self._scores.setdefault(thr, []).append(det_scores.astype(np.float64))
            self._tp.setdefault(thr, []).append(tp)
        # Centre-distance matching: one-to-one, Hungarian within the gate.
        if len(det_boxes) and len(gt_boxes):
            d = np.hypot(
                det_boxes[:, None, 0] - gt_boxes[None, :, 0],
                det_boxes[:, None, 1] - gt_boxes[None, :, 1],
            )
            cost = np.where(d <= self.match_distance, d, 1e6)
            rows, cols = linear_sum_assignment(cost)
            ok = cost[rows, cols] <= self.match_distance
            self.matched_det += int(ok.sum())
            self.matched_gt += int(ok.sum())
            self.matched_occluded += int(gt_occluded[cols[ok]].sum())
            self.matched_hidden += int(hidden[cols[ok]].sum())
        self._ranked.append(
            self._greedy_centre_match(det_boxes, det_scores, gt_boxes, gt_occluded, hidden)
        )

    def _greedy_centre_match(
        self,
        det_boxes: np.ndarray,
        det_scores: np.ndarray,
        gt_boxes: np.ndarray,
        gt_occluded: np.ndarray,
        hidden: np.ndarray,
    ) -> np.ndarray:
        """(D, 4) score, tp, tp on an occluded object, tp on a hidden one (score order)."""
        out = np.zeros((len(det_boxes), 4))
        out[:, 0] = det_scores
        if not len(det_boxes) or not len(gt_boxes):
            return out
        d = np.hypot(
            det_boxes[:, None, 0] - gt_boxes[None, :, 0],
            det_boxes[:, None, 1] - gt_boxes[None, :, 1],
        )
        taken = np.zeros(len(gt_boxes), dtype=bool)
        for i in np.argsort(-det_scores, kind="stable"):
            cand = np.where(taken | (d[i] > self.match_distance), np.inf, d[i])
            g = int(np.argmin(cand))
            if np.isfinite(cand[g]):
                taken[g] = True
                out[i, 1:] = (1.0, float(gt_occluded[g]), float(hidden[g]))
        return out

    def at_precision(self, precision: float) -> dict[str, float]:
        """Recall, RSU-occluded and RSU-hidden recall at the lowest score cut whose
        precision is ≥ ``precision`` (NaN recall terms where no cut reaches it)."""
        ranked = np.concatenate(self._ranked) if self._ranked else np.zeros((0, 4))
        ranked = ranked[np.argsort(-ranked[:, 0], kind="stable")]
        cum = np.cumsum(ranked[:, 1:], axis=0)
        ok = np.nonzero(cum[:, 0] / np.arange(1, len(ranked) + 1) >= precision - 1e-12)[0]
        tp, occ, hid, score = (*cum[ok[-1]], ranked[ok[-1], 0]) if ok.size else (np.nan,) * 4

        def share(n: float, of: int) -> float:
            return float(n / of) if of else float("nan")

        return {
            "recall": share(tp, self.n_gt),
            "rsu_occluded_recall": share(occ, self.n_occluded),
            "rsu_hidden_recall": share(hid, self.n_hidden),
            "score": float(score),
        }

    def pr_curve(self, basis: str = "centre", points: int = 101) -> dict[str, list[float]]:
        """Precision against recall at every score cut, detections ranked globally,
        sampled at up to ``points`` evenly spaced cuts. ``basis``: "centre" (the 1.5 m
        greedy match, with the RSU-occluded and RSU-hidden recall at each cut: a
        flag's curve ends at its ceiling) or "iou@0.3" / "iou@0.5" / "iou@0.7"."""
        if basis == "centre":
            ranked = np.concatenate(self._ranked) if self._ranked else np.zeros((0, 4))
            ranked = ranked[np.argsort(-ranked[:, 0], kind="stable")]
            scores, hits = ranked[:, 0], ranked[:, 1:]
        else:
            thr = float(basis.removeprefix("iou@"))
            if thr not in IOU_THRESHOLDS:
                raise ValueError(f"basis must be centre or iou@ one of {IOU_THRESHOLDS}")
            scores = np.concatenate(self._scores.get(thr, [np.zeros(0)]))
            tp = np.concatenate(self._tp.get(thr, [np.zeros(0, bool)]))
            order = np.argsort(-scores, kind="stable")
            scores, hits = scores[order], tp[order, None].astype(np.float64)
        if scores.size == 0:
            return {"score": [], "recall": [], "precision": []}
        cum = np.cumsum(hits, axis=0)
        pick = np.unique(np.linspace(0, len(scores) - 1, points).round().astype(int))

        def share(counts: np.ndarray, of: int) -> list[float]:
            return (counts[pick] / of).tolist() if of else [float("nan")] * pick.size

        out = {
            "score": scores[pick].tolist(),
            "recall": share(cum[:, 0], self.n_gt),
            "precision": (cum[pick, 0] / (pick + 1)).tolist(),
        }
        if basis == "centre":
            out["rsu_occluded_recall"] = share(cum[:, 1], self.n_occluded)
            out["rsu_hidden_recall"] = share(cum[:, 2], self.n_hidden)
        return out

    def average_precision(self, thr: float) -> float:
        if self.n_gt == 0:
            return float("nan")
        scores = np.concatenate(self._scores.get(thr, [np.zeros(0)]))
        tp = np.concatenate(self._tp.get(thr, [np.zeros(0, bool)]))
        if scores.size == 0:
            return 0.0
        order = np.argsort(-scores, kind="stable")
        tp = tp[order].astype(np.float64)
        cum_tp = np.cumsum(tp)
        recall = cum_tp / self.n_gt
        precision = cum_tp / np.arange(1, len(tp) + 1)
        mrec = np.concatenate([[0.0], recall, [1.0]])
        mpre = np.concatenate([[0.0], precision, [0.0]])
        mpre = np.maximum.accumulate(mpre[::-1])[::-1]
        idx = np.nonzero(mrec[1:] != mrec[:-1])[0]
        return float(np.sum((mrec[idx + 1] - mrec[idx]) * mpre[idx + 1]))

    def summary(self) -> dict[str, float]:
        out = {f"ap@{thr:.1f}": self.average_precision(thr) for thr in IOU_THRESHOLDS}
        out["recall"] = self.matched_gt / self.n_gt if self.n_gt else float("nan")
        out["precision"] = self.matched_det / self.n_det if self.n_det else float("nan")
        out["rsu_occluded_recall"] = (
            self.matched_occluded / self.n_occluded if self.n_occluded else float("nan")
        )
        out["rsu_hidden_recall"] = (
            self.matched_hidden / self.n_hidden if self.n_hidden else float("nan")
        )
        out["gt"] = float(self.n_gt)
        out["rsu_hidden_gt"] = float(self.n_hidden)
        out["rsu_occluded_gt"] = float(self.n_occluded)
        out["detections"] = float(self.n_det)
        matched = self.at_precision(self.matched_precision)
        out["matched_precision"] = self.matched_precision
        for key, value in matched.items():
            out[f"{key}_at_precision"] = value
        return out
