"""Mechanism 1: occlusion-aware contributor selection (paper eq. 2) and the other selectors.

Eq. 2, s_j = Σ_(u,v) ψ_j(u, v) · (1 − ψ_rsu(u, v)) on the RSU grid, with ψ_j a CAV's
PSM (max over anchors) warped into the RSU frame, is kept as ``occlusion_scores`` +
``select_top`` (the paper's top-K). ψ counts only where it is confident (≥
``confident``, 0.5 by default; 0 turns it off): a focal-loss PSM sits near 0.01 on
empty ground, and summed over the ~10⁴ cells an agent covers that background
outweighs the few cells of its objects, ranking CAVs by how much of the RSU's grid
they overlap (the nearest first) rather than by what they add.

``select_blind_greedy`` is the occlusion-aware selector the edge runs: the same
reduction of the CAV's PSM against the RSU's, restricted to the RSU's *blind cells*
(no RSU evidence ≥ 0.1 within one cell, the test the risk score's occlusion weight
uses) and made set-aware: each pick takes the CAV with the most confident evidence
(ψ_j ≥ 0.3) on blind cells that no earlier pick covers, a pick covering its confident
cells and their neighbours (``docs/decisions/2026-12-12-blind-cell-selector.md`` says
why). CAVs beyond the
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

from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.ndimage import label, maximum_filter

from conductor.perception.fusion import pairwise_theta, warp
from conductor.perception.grid import BevGrid


def warped_confidence(
    confidence: list[np.ndarray], poses: list[np.ndarray], rsu_pose: np.ndarray, grid: BevGrid
) -> np.ndarray:
    """(J, H, W): each agent's (H, W) confidence (its PSM's max over anchors)
    resampled on the RSU grid."""
    maps = torch.from_numpy(np.stack(confidence).astype(np.float32, copy=False))[:, None]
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


DISTANCE_GATE_M = 50.0  # the edge's default: CAVs farther from the RSU are not candidates


def eligible(cav_xy: np.ndarray, gate_m: float) -> np.ndarray:
    return np.hypot(cav_xy[:, 0], cav_xy[:, 1]) <= gate_m


def select_top(scores: np.ndarray, ok: np.ndarray, k: int) -> np.ndarray:
    """The k eligible candidates of highest score (stable: ties keep candidate order)."""
    idx = np.nonzero(ok)[0]
    order = idx[np.argsort(-scores[idx], kind="stable")]
    return order[:k]


def rsu_blind_cells(rsu_conf: np.ndarray, threshold: float = 0.1, reach: int = 1) -> np.ndarray:
    """(H, W) bool: cells with no RSU confidence ≥ ``threshold`` within ``reach`` cells.

    The reach absorbs the one-cell offsets between the RSU's PSM peak on an object and
    a CAV's warped one, so an object the RSU sees is not counted as blind at its edge.
    """
    near = maximum_filter(rsu_conf, size=2 * reach + 1) if reach > 0 else rsu_conf
    return near < threshold


def _blind_evidence(
    cav_conf: np.ndarray, blind: np.ndarray, confident: float, cover_reach: int
) -> tuple[np.ndarray, np.ndarray]:
    """(J, H, W) confident CAV evidence on blind cells and the cells each CAV covers
    (its evidence grown by ``cover_reach`` 4-neighbour steps)."""
    evidence = np.where(cav_conf >= confident, cav_conf, 0.0) * blind[None]
    return evidence, _grown(evidence > 0, cover_reach)


def _grown(mask: np.ndarray, steps: int) -> np.ndarray:
    """``mask`` (..., H, W) grown by ``steps`` 4-neighbour steps over its last two axes."""
    for _ in range(steps):
        grown = mask.copy()
        grown[..., 1:, :] |= mask[..., :-1, :]
        grown[..., :-1, :] |= mask[..., 1:, :]
        grown[..., :, 1:] |= mask[..., :, :-1]
        grown[..., :, :-1] |= mask[..., :, 1:]
        mask = grown
    return mask


def select_blind_greedy(
    cav_conf: np.ndarray,
    blind: np.ndarray,
    ok: np.ndarray,
    k: int,
    confident: float = 0.3,
    cover_reach: int = 1,
) -> np.ndarray:
    """Up to k eligible CAVs (indices), each adding the most uncovered blind evidence.

    cav_conf (J, H, W): the CAVs' PSMs on the RSU grid; blind (H, W): the RSU's blind
    cells. A pick's gain is Σ ψ_j over blind cells where ψ_j ≥ ``confident`` that no
    earlier pick covers; it then covers its confident blind cells and those within
    ``cover_reach`` 4-neighbour steps of them, so that another CAV's view of the same object, warped
    one cell off, is not counted as new. Ties (no evidence left) keep candidate order.
    """
    evidence, covers = _blind_evidence(cav_conf, blind, confident, cover_reach)
    j = len(cav_conf)
    return greedy_cover(
        evidence.reshape(j, -1), covers.reshape(j, -1), np.ones(evidence[0].size, bool), ok, k
    )


@dataclass(frozen=True)
class Contributions:
    """What each CAV of the blind-cell greedy order adds, in that order.

    ``order`` (E,) the eligible CAVs (indices), best first (the greedy's order, so the
    first k are exactly ``select_blind_greedy(..., k)``); ``evidence`` (E,) each pick's
    marginal gain Σ ψ over still-uncovered confident blind cells; ``new_objects`` (E,)
    the connected blobs (8-neighbour) of those newly covered confident cells: the
    objects the pick brings that neither the RSU nor an earlier pick sees. Both fall
    along the order (diminishing returns) and are 0 for a CAV that adds nothing.

    ``repeats`` (E, E), optional: ``repeats[i, n]`` is how many of pick i's confident
    blobs earlier picks already saw ``n`` times (n ≥ 1; a blob's count is the most
    views of any of its cells): the repeated views a pick brings, which fusion turns
    into confidence and position rather than new objects.
    """

    order: np.ndarray
    evidence: np.ndarray
    new_objects: np.ndarray
    repeats: np.ndarray | None = None

    def objects_added(self, k: int) -> int:
        """New objects the first ``k`` picks bring together."""
        return int(self.new_objects[: max(0, k)].sum())

    def views_added(self, k: int, decay: float) -> float:
        """The repeated views of the first ``k`` picks, the n-th repeat of an object
        worth ``decay``ⁿ of a new object (0: repeated views are worth nothing)."""
        if self.repeats is None or decay <= 0.0 or k <= 0 or not self.repeats.size:
            return 0.0
        worth = decay ** np.arange(self.repeats.shape[1], dtype=float)
        worth[0] = 0.0
        return float((self.repeats[:k] @ worth).sum())

    @classmethod
    def none(cls) -> Contributions:
        empty = np.zeros(0, np.int64)
        return cls(empty, np.zeros(0), empty)


def blind_cell_contributions(
    cav_conf: np.ndarray,
    blind: np.ndarray,
    ok: np.ndarray,
    confident: float = 0.3,
    cover_reach: int = 1,
    weak: np.ndarray | None = None,
    limit: int | None = None,
) -> Contributions:
    """The greedy order of every eligible CAV with what each adds (see
    :class:`Contributions`); the selection is ``select_blind_greedy``'s. ``limit``: stop
    after that many picks (the order's head is the same; the controller passes the most
    CAVs it could afford).

    ``weak`` (H, W), a superset of ``blind``: where the RSU sees too little to detect
    (its ψ low but not nil); new objects are counted there, so that a CAV that makes
    an object the RSU sees only faintly confident counts too. The order stays the
    selector's (gains on ``blind``)."""
    evidence = BlindEvidence.build(cav_conf, blind, ok, confident, cover_reach, weak)
    return evidence.contributions(ok, limit)


@dataclass(frozen=True)
class _Sparse:
    """One CAV's cells (flat indices of the RSU grid) as the greedy reads them (its
    confident blind cells and their ψ are in ``BlindEvidence.cells`` / ``values``)."""

    covers: np.ndarray  # what a pick closes: ``evidence`` grown by the cover reach
    mine: np.ndarray  # its objects' cells (confident on ``weak``)
    blob_of_mine: np.ndarray  # each of ``mine``'s blob (8-neighbour), 1..blobs
    blobs: int
    seen: np.ndarray  # ``mine`` grown by the cover reach: what counts as viewed
    box: tuple[int, int, int, int]  # rows, cols of ``mine``'s bounding box (r0, r1, c0, c1)


@dataclass(frozen=True)
class BlindEvidence:
    """Every eligible CAV's blind-cell evidence, read once per update; ``contributions``
    then runs the greedy on any subset of them (the age-limited orders of the K search)
    on the few cells each CAV covers, not on the whole grid."""

    shape: tuple[int, int]
    pool: np.ndarray  # the eligible CAVs read (indices), in candidate order
    cavs: tuple[_Sparse, ...]  # each of ``pool``'s
    owner: np.ndarray  # every evidence cell of every CAV: its CAV's position in pool,
    cells: np.ndarray  # its flat index
    values: np.ndarray  # and its ψ
    _blob_memo: dict = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def build(
        cls,
        cav_conf: np.ndarray,
        blind: np.ndarray,
        ok: np.ndarray,
        confident: float = 0.3,
        cover_reach: int = 1,
        weak: np.ndarray | None = None,
    ) -> BlindEvidence:
        pool = np.nonzero(ok)[0]  # only the eligible CAVs are read
        conf = cav_conf[pool]
        evidence, covers = _blind_evidence(conf, blind, confident, cover_reach)
        count = evidence if weak is None else np.where(conf >= confident, conf, 0.0) * weak
        mine = count > 0
        seen = _grown(mine, cover_reach)
        eight = np.ones((3, 3), bool)
        width = blind.shape[1]
        cavs, cells, values, owner = [], [], [], []
        for k in range(len(pool)):
            confident_blind = np.flatnonzero(evidence[k])
            cells.append(confident_blind)
            values.append(evidence[k].reshape(-1)[confident_blind].astype(np.float64))
            owner.append(np.full(confident_blind.size, k, np.int64))
            labels, blobs = label(mine[k], structure=eight)
            own = np.flatnonzero(mine[k])
            rows, cols = own // width, own % width
            box = (
                (int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1)
                if own.size
                else (0, 0, 0, 0)
            )
            cavs.append(
                _Sparse(
                    np.flatnonzero(covers[k]),
                    own,
                    labels.reshape(-1)[own].astype(np.int64),
                    int(blobs),
                    np.flatnonzero(seen[k]),
                    box,
                )
            )

        def joined(parts: list[np.ndarray], dtype) -> np.ndarray:
            return np.concatenate(parts) if parts else np.zeros(0, dtype)

        return cls(
            (int(blind.shape[0]), int(width)),
            pool.astype(np.int64),
            tuple(cavs),
            joined(owner, np.int64),
            joined(cells, np.int64),
            joined(values, np.float64),
        )

    def contributions(self, ok: np.ndarray, limit: int | None = None) -> Contributions:
        """The greedy order of the CAVs of ``ok`` (each read in :meth:`build`), with what
        each adds; at most ``limit`` picks. Ties keep candidate order."""
        ok = np.asarray(ok, bool)
        if (ok & ~np.isin(np.arange(len(ok)), self.pool)).any():
            raise ValueError("some CAVs of ok were not eligible when the evidence was read")
        inside = ok[self.pool] if self.pool.size else np.zeros(0, bool)  # per pool position
        n_ok = int(inside.sum())
        picks = n_ok if limit is None else max(0, min(n_ok, int(limit)))
        size = self.shape[0] * self.shape[1]
        open_cells = np.ones(size, bool)
        views = np.zeros(size, np.int64)  # how many picks saw each cell's object
        n_pool = len(self.pool)
        eight = np.ones((3, 3), bool)
        order, gains, blobs = [], [], []
        repeats = np.zeros((picks, n_ok), np.int64)  # a pick's views before it: at most i
        taken = ~inside  # outside the subset: never picked
        for i in range(picks):
            weights = self.values * open_cells[self.cells]
            gain = np.bincount(self.owner, weights=weights, minlength=n_pool)
            gain[taken] = -1.0
            k = int(np.argmax(gain))
            c = self.cavs[k]
            order.append(int(self.pool[k]))
            gains.append(float(gain[k]))
            blobs.append(self._new_blobs(k, views, eight))
            if c.mine.size and i > 0:
                before = np.zeros(c.blobs + 1, np.int64)  # each blob's most views
                np.maximum.at(before, c.blob_of_mine, views[c.mine])
                np.add.at(repeats[i], before[1:], 1)
                repeats[i, 0] = 0
            taken[k] = True
            open_cells[c.covers] = False
            views[c.seen] += 1
        return Contributions(
            np.array(order, np.int64), np.array(gains, float), np.array(blobs, np.int64), repeats
        )

    def _new_blobs(self, k: int, views: np.ndarray, eight: np.ndarray) -> int:
        """Blobs (8-neighbour) of pool CAV ``k``'s object cells no pick has seen yet
        (remembered per unseen set: the age-limited orders meet the same ones often)."""
        c = self.cavs[k]
        unseen = views[c.mine] == 0
        if unseen.all():
            return c.blobs
        if not unseen.any():
            return 0
        key = (k, np.packbits(unseen).tobytes())
        found = self._blob_memo.get(key)
        if found is not None:
            return found
        new = c.mine[unseen]
        r0, r1, c0, c1 = c.box
        crop = np.zeros((r1 - r0, c1 - c0), bool)
        width = self.shape[1]
        crop[new // width - r0, new % width - c0] = True
        count = int(label(crop, structure=eight)[1])
        self._blob_memo[key] = count
        return count


def greedy_cover(
    weight: np.ndarray, covers: np.ndarray, open_cells: np.ndarray, ok: np.ndarray, k: int
) -> np.ndarray:
    """Greedy maximum coverage: up to k eligible candidates (indices), each with the
    largest Σ weight over cells still open; a pick closes the cells it ``covers``.

    weight (J, C) float, covers (J, C) bool, open_cells (C,) bool. Ties keep
    candidate order.
    """
    open_cells = open_cells.copy()
    chosen: list[int] = []
    for _ in range(min(k, int(ok.sum()))):
        gain = weight @ open_cells.astype(weight.dtype)
        gain[~ok] = -1.0
        gain[chosen] = -1.0
        j = int(np.argmax(gain))
        chosen.append(j)
        open_cells &= ~covers[j]
    return np.array(chosen, dtype=np.int64)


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
    return greedy_cover(vis.astype(float), vis, unseen, ok, k)
