"""Training under a wall-clock budget: warm-up + cosine schedule, periodic checkpoints.

Shared by every model's training loop. ``step(lr_scale)`` performs one optimisation
step at ``base_lr * lr_scale`` and returns its loss.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from conductor.core.clock import Clock, WallClock


def lr_scale(fraction: float, warmup: float = 0.03, floor: float = 0.02) -> float:
    """Linear warm-up over the first ``warmup`` of the budget, then cosine to ``floor``."""
    warm = min(1.0, fraction / warmup) if warmup > 0 else 1.0
    return warm * (floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * min(fraction, 1.0))))


def run_budgeted(
    step: Callable[[float], float],
    minutes: float,
    max_steps: int,
    on_progress: Callable[[int, float], None] | None = None,
    checkpoint: Callable[[int], None] | None = None,
    checkpoint_every_s: float = 300.0,
    clock: Clock | None = None,
) -> list[float]:
    """Call ``step`` until the time budget or ``max_steps`` runs out; returns the losses."""
    clock = clock or WallClock()
    start = last = clock.now()
    budget = minutes * 60.0
    losses: list[float] = []
    while len(losses) < max_steps:
        elapsed = clock.now() - start
        if elapsed > budget:
            break
        losses.append(step(lr_scale(elapsed / budget if budget > 0 else 1.0)))
        if on_progress:
            window = losses[-50:]
            on_progress(len(losses), sum(window) / len(window))
        if checkpoint and clock.now() - last > checkpoint_every_s:
            checkpoint(len(losses))
            last = clock.now()
    return losses
