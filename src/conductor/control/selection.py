"""Mechanism 1: occlusion-aware contributor scores (paper eq. 2) and the other selectors.

s_j = Σ_(u,v) ψ_j(u, v) · (1 − ψ_rsu(u, v)) on the RSU grid, with ψ_j a CAV's PSM
(max over anchors) warped into the RSU frame. ψ counts only where it is confident
(≥ ``confident``, 0.5 by default; 0 turns it off): a focal-loss PSM sits near 0.01 on
empty ground, and summed over the ~10⁴ cells an agent covers that background
outweighs the few cells of its objects, ranking CAVs by how much of the RSU's grid
they overlap (the nearest first) rather than by what they add. CAVs beyond the
distance gate (50 m from the RSU) are not eligible.

``shadow_visibility`` / ``select_shadow_greedy`` are the geometric alternative of the
authors' deployed selector: with the previous update's tracks as blockers (radius
1.2 m), a 2 m cell is in an observer's shadow when it lies within a blocker's angular
half-width atan(r/d) and beyond it; CAVs are picked greedily by how many cells of the
RSU's shadow (inside the locale) they see that no CAV picked so far sees.
Selectors return the chosen CAV positions (indices into the candidate list), best
first.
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


def occlusion_scores(
    cav_conf: np.ndarray, rsu_conf: np.ndarray, confident: float = 0.5
) -> np.ndarray:
    """(J,) Σ ψ_j (1 − ψ_rsu) over the grid; cav_conf (J, H, W), rsu_conf (H, W).

    Values below ``confident`` count as 0 on both sides.
    """
    cav = np.where(cav_conf >= confident, cav_conf, 0.0)
    rsu = np.where(rsu_conf >= confident, rsu_conf, 0.0)
    return np.einsum("jhw,hw->j", cav, 1.0 - rsu)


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


SHADOW_CELL_M = 2.0


def shadow_cells(half_extent: float, cell: float = SHADOW_CELL_M) -> np.ndarray:
    """(C, 2) centres of the shadow grid (RSU frame, metres)."""
    g = np.arange(-half_extent, half_extent, cell) + cell / 2
    gx, gy = np.meshgrid(g, g)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def shadow_visibility(
    observer: np.ndarray,
    blockers: np.ndarray,
    cells: np.ndarray,
    radius: float = 1.2,
    max_range: float = 60.0,
) -> np.ndarray:
    """(C,) bool: cells within ``max_range`` of ``observer`` and in no blocker's shadow.

    Blockers within 1.5 m of the observer are its own body and are ignored.
    """
    d = cells - observer
    dist = np.hypot(d[:, 0], d[:, 1])
    ang = np.arctan2(d[:, 1], d[:, 0])
    b = np.asarray(blockers, float).reshape(-1, 2) - observer
    bd = np.hypot(b[:, 0], b[:, 1])
    keep = bd > 1.5
    b, bd = b[keep], bd[keep]
    if len(b) == 0:
        return dist <= max_range
    half_width = np.arctan2(radius, bd)
    diff = np.abs(
        (ang[:, None] - np.arctan2(b[:, 1], b[:, 0])[None, :] + np.pi) % (2 * np.pi) - np.pi
    )
    shadow = ((diff < half_width[None, :]) & (dist[:, None] > bd[None, :] + radius)).any(axis=1)
    return ~shadow & (dist <= max_range)


def select_shadow_greedy(
    cav_xy: np.ndarray,
    blockers: np.ndarray,
    ok: np.ndarray,
    k: int,
    half_extent: float,
    locale_radius: float = 60.0,
) -> np.ndarray:
    """Up to k eligible CAVs (indices), each adding the most unseen RSU-shadow cells.

    Ties (e.g. no shadow left to cover) keep candidate order.
    """
    cells = shadow_cells(half_extent)
    inside = np.hypot(cells[:, 0], cells[:, 1]) <= locale_radius
    rsu_sees = shadow_visibility(np.zeros(2), blockers, cells, max_range=2 * half_extent)
    unseen = inside & ~rsu_sees
    vis = np.array([shadow_visibility(xy, blockers, cells) for xy in np.asarray(cav_xy)])
    vis = vis.reshape(len(cav_xy), len(cells))
    chosen: list[int] = []
    for _ in range(min(k, int(ok.sum()))):
        gain = (vis & unseen[None, :]).sum(axis=1).astype(float)
        gain[~ok] = -1.0
        gain[chosen] = -1.0
        j = int(np.argmax(gain))
        chosen.append(j)
        unseen &= ~vis[j]
    return np.array(chosen, dtype=np.int64)
