"""CLEAR-MOT (MOTA, MOTP, ID switches) and IDF1 with centre-distance matching.

Per frame (the CLEAR rules, as py-motmetrics applies them): a ground-truth object
keeps its previous hypothesis if that one is still within the gate; the rest are
matched by the Hungarian method on centre distance within the gate. An ID switch is
counted when an object is matched to a different hypothesis than at its last match.
IDF1 matches whole trajectories one-to-one to maximise the frames they agree on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment


@dataclass
class MotAccumulator:
    gate: float = 2.0
    frames: int = 0
    gt_count: int = 0
    hyp_count: int = 0
    matches: int = 0
    misses: int = 0
    false_positives: int = 0
    switches: int = 0
    distance_sum: float = 0.0
    _last: dict[int, int] = field(default_factory=dict)
    _pair_frames: dict[tuple[int, int], int] = field(default_factory=dict)
    _gt_frames: dict[int, int] = field(default_factory=dict)
    _hyp_frames: dict[int, int] = field(default_factory=dict)

    def update(
        self,
        gt_id_array: np.ndarray,
        gt_xy: np.ndarray,
        hyp_id_array: np.ndarray,
        hyp_xy: np.ndarray,
    ) -> None:
        self.frames += 1
        gt_ids = [int(i) for i in gt_id_array]
        hyp_ids = [int(i) for i in hyp_id_array]
        self.gt_count += len(gt_ids)
        self.hyp_count += len(hyp_ids)
        for g in gt_ids:
            self._gt_frames[g] = self._gt_frames.get(g, 0) + 1
        for h in hyp_ids:
            self._hyp_frames[h] = self._hyp_frames.get(h, 0) + 1
        if gt_ids and hyp_ids:
            dist = np.hypot(
                gt_xy[:, None, 0] - hyp_xy[None, :, 0], gt_xy[:, None, 1] - hyp_xy[None, :, 1]
            )
            within = dist <= self.gate
            # IDF1 bookkeeping: every (object, hypothesis) pair within the gate.
            for gi, hj in zip(*np.nonzero(within), strict=True):
                key = (gt_ids[gi], hyp_ids[hj])
                self._pair_frames[key] = self._pair_frames.get(key, 0) + 1
        else:
            dist = np.zeros((len(gt_ids), len(hyp_ids)))
            within = dist <= self.gate
        matched: list[tuple[int, int]] = []
        free_g = set(range(len(gt_ids)))
        free_h = set(range(len(hyp_ids)))
        hyp_index = {h: j for j, h in enumerate(hyp_ids)}
        for gi, g in enumerate(gt_ids):  # keep valid previous correspondences
            j = hyp_index.get(self._last.get(g, -1))
            if j is not None and j in free_h and within[gi, j]:
                matched.append((gi, j))
                free_g.discard(gi)
                free_h.discard(j)
        if free_g and free_h:
            rows = sorted(free_g)
            cols = sorted(free_h)
            sub = dist[np.ix_(rows, cols)]
            cost = np.where(sub <= self.gate, sub, 1e9)
            for r, c in zip(*linear_sum_assignment(cost), strict=True):
                if cost[r, c] <= self.gate:
                    matched.append((rows[r], cols[c]))
        for gi, j in matched:
            g, h = gt_ids[gi], hyp_ids[j]
            if g in self._last and self._last[g] != h:
                self.switches += 1
            self._last[g] = h
            self.distance_sum += float(dist[gi, j])
        self.matches += len(matched)
        self.misses += len(gt_ids) - len(matched)
        self.false_positives += len(hyp_ids) - len(matched)

    def idf1(self) -> float:
        if self.gt_count + self.hyp_count == 0:
            return float("nan")
        gts = sorted(self._gt_frames)
        hyps = sorted(self._hyp_frames)
        if not gts or not hyps:
            return 0.0
        gi = {g: i for i, g in enumerate(gts)}
        hi = {h: i for i, h in enumerate(hyps)}
        agree = np.zeros((len(gts), len(hyps)))
        for (g, h), n in self._pair_frames.items():
            agree[gi[g], hi[h]] = n
        rows, cols = linear_sum_assignment(-agree)
        idtp = float(agree[rows, cols].sum())
        return 2 * idtp / (self.gt_count + self.hyp_count)

    def summary(self) -> dict[str, float]:
        gt = max(self.gt_count, 1)
        return {
            "frames": float(self.frames),
            "gt": float(self.gt_count),
            "mota": 1.0 - (self.misses + self.false_positives + self.switches) / gt,
            "motp": self.distance_sum / self.matches if self.matches else float("nan"),
            "id_switches": float(self.switches),
            "misses": float(self.misses),
            "false_positives": float(self.false_positives),
            "idf1": self.idf1(),
        }
