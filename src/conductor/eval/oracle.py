"""The ground-truth oracle selector: an evaluation strategy, injected into the edge.

Greedy forward selection: each pick is the eligible CAV whose addition to the RSU
and the CAVs picked so far gives the most correct detections (1.5 m one-to-one
centre matches against the visible in-locale ground truth of the current frame).
The edge never sees ground truth: the replay engine hands each frame to
:meth:`OracleSelector.observe` before the edge's step, and the pipeline calls the
selector through the same :class:`~conductor.control.selectors.Selector` protocol as
every other strategy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from conductor.control.selectors import SelectionContext
from conductor.core.contracts import Detections, Frame
from conductor.core.errors import ConductorError
from conductor.eval.metrics import centre_hits, visible_ground_truth


@dataclass
class OracleSelector:
    half_extent: float
    gate_m: float = 1.5
    _score: Callable[[Detections], int] | None = field(default=None, repr=False)

    def observe(self, frame: Frame) -> None:
        """Take the ground truth of the frame the next step fuses."""
        boxes, _, _ = visible_ground_truth(frame, self.half_extent)
        self._score = lambda det: int(centre_hits(boxes, det.boxes, self.gate_m).sum())

    def __call__(self, ctx: SelectionContext, k: int) -> np.ndarray:
        if self._score is None:
            raise ConductorError("the oracle selector needs ground truth for every step")
        chosen: list[int] = []
        candidates = np.nonzero(ctx.ok)[0]
        for _ in range(min(k, len(candidates))):
            best, best_score = -1, -1
            for c in candidates:
                if int(c) in chosen:
                    continue
                score = self._score(ctx.detect([*chosen, int(c)]))
                if score > best_score:
                    best, best_score = int(c), score
            chosen.append(best)
        return np.array(chosen, dtype=np.int64)
