"""Training MTR-lite on simulator traffic logs.

Loss (as MTR): the positive query is the one whose intention point lies nearest the
ground-truth endpoint; its trajectory takes a bivariate-Gaussian NLL over the valid
future steps, and every query's logit a cross-entropy towards the positive one.
AdamW with a warm-up and cosine decay over a wall-clock budget; random rotations of
the agent frame are not needed (the inputs are agent-centric already).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from conductor.core.budget import run_budgeted
from conductor.prediction.data import TrajectoryLog, make_batch, sample_index
from conductor.prediction.model import MTRLite, gmm_nll, to_tensors


@dataclass(frozen=True)
class PredTrainConfig:
    minutes: float = 40.0
    max_steps: int = 1_000_000
    batch: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    score_weight: float = 1.0
    seed: int = 0


def last_valid_endpoint(future: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(B, 2) the last valid future point of each sample."""
    idx = np.where(valid.any(1), valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1), 0)
    return future[np.arange(len(future)), idx]


def intention_points(logs: list[TrajectoryLog], count: int, seed: int = 0) -> np.ndarray:
    """k-means (Lloyd, k-means++ start) over 5 s endpoints of the training samples."""
    rng = np.random.default_rng(seed)
    ends = []
    for i, log in enumerate(logs):
        idx = sample_index(log, stride=10)
        if len(idx) == 0:
            continue
        take = idx[rng.choice(len(idx), min(len(idx), 400), replace=False)]
        batch = make_batch(logs, [(i, int(f), int(c)) for f, c in take])
        full = batch.future_valid.all(axis=1)
        ends.append(batch.future[full, -1])
    points = np.concatenate(ends).astype(np.float64)
    centres = [points[rng.integers(len(points))]]
    for _ in range(count - 1):
        d2 = np.min(((points[:, None] - np.asarray(centres)[None]) ** 2).sum(-1), axis=1)
        centres.append(points[rng.choice(len(points), p=d2 / d2.sum())])
    c = np.asarray(centres)
    for _ in range(50):
        assign = np.argmin(((points[:, None] - c[None]) ** 2).sum(-1), axis=1)
        new = np.array(
            [points[assign == k].mean(0) if np.any(assign == k) else c[k] for k in range(count)]
        )
        if np.allclose(new, c):
            break
        c = new
    return c.astype(np.float32)


def loss_of(model: MTRLite, batch_np, cfg: PredTrainConfig) -> torch.Tensor:
    traj, logits = model(to_tensors(batch_np))
    end = torch.from_numpy(last_valid_endpoint(batch_np.future, batch_np.future_valid))
    positive = torch.cdist(end[:, None], model.intentions[None])[:, 0].argmin(-1)
    rows = torch.arange(len(positive))
    nll = gmm_nll(
        traj[rows, positive],
        torch.from_numpy(batch_np.future),
        torch.from_numpy(batch_np.future_valid),
    )
    return nll.mean() + cfg.score_weight * F.cross_entropy(logits, positive)


def train(
    model: MTRLite,
    logs: list[TrajectoryLog],
    cfg: PredTrainConfig,
    on_progress: Callable[[int, float], None] | None = None,
    checkpoint: Callable[[int], None] | None = None,
) -> list[float]:
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    index = [(i, int(f), int(c)) for i, log in enumerate(logs) for f, c in sample_index(log)]
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    model.train()

    def step(scale: float) -> float:
        for group in opt.param_groups:
            group["lr"] = cfg.lr * scale
        picks = [index[k] for k in rng.choice(len(index), cfg.batch, replace=False)]
        loss = loss_of(model, make_batch(logs, picks), cfg)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        return float(loss.detach())

    losses = run_budgeted(step, cfg.minutes, cfg.max_steps, on_progress, checkpoint)
    model.eval()
    return losses
