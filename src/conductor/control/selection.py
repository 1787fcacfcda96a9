"""Mechanism 1: occlusion-aware contributor scores (paper eq. 2) and the other selectors.

s_j = Σ_(u,v) ψ_j(u, v) · (1 − ψ_rsu(u, v)) on the RSU grid, with ψ_j a CAV's PSM
(max over anchors) warped into the RSU frame. CAVs beyond the distance gate (50 m
from the RSU) are not eligible. Selectors are interchangeable callables returning
the chosen CAV positions (indices into the candidate list), best first.
"""

from __future__ import annotations

import numpy as np
import torch

from conductor.perception.fusion import pairwise_theta, warp
from conductor.perception.grid import BevGrid


def warped_confidence(
    psms: list[np.ndarray], poses: list[np.ndarray], rsu_pose: np.ndarray, grid: BevGrid
) -> np.ndarray:
    """(J, H, W): each agent's PSM (max over anchors) resampled on the RSU grid."""
    maps = torch.from_numpy(np.stack([p.max(axis=0) for p in psms]).astype(np.float32))[:, None]
    thetas = torch.from_numpy(np.stack([pairwise_theta(p, rsu_pose, grid) for p in poses]))
    return warp(maps, thetas)[:, 0].numpy()


def occlusion_scores(cav_conf: np.ndarray, rsu_conf: np.ndarray) -> np.ndarray:
    """(J,) Σ ψ_j (1 − ψ_rsu) over the grid; cav_conf (J, H, W), rsu_conf (H, W)."""
    return np.einsum("jhw,hw->j", cav_conf, 1.0 - rsu_conf)


def eligible(cav_xy: np.ndarray, gate_m: float) -> np.ndarray:
    return np.hypot(cav_xy[:, 0], cav_xy[:, 1]) <= gate_m


def select_top(scores: np.ndarray, ok: np.ndarray, k: int) -> np.ndarray:
    """The k eligible candidates of highest score (stable: ties keep candidate order)."""
    idx = np.nonzero(ok)[0]
    order = idx[np.argsort(-scores[idx], kind="stable")]
    return order[:k]


def select_random(n: int, ok: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    idx = np.nonzero(ok)[0]
    return rng.choice(idx, size=min(k, len(idx)), replace=False) if len(idx) else idx
