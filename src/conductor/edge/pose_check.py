"""Pose consistency: does a contributor's map agree with the RSU's where they overlap?

A key holder can lie about where it is (issue #22's *pose forgery*: a real CAV
uplinking features under a shifted pose plants objects where there are none and hides
the ones it sees). The edge cannot check a pose against the truth, but it holds a
second opinion on the same scene: the RSU's own PSM. Objects that both see appear in
both maps; under the claimed pose they must coincide. Under a pose shifted by *d* they
coincide after a shift of −*d* instead.

The check works on *objects*, not cells: the 3 × 3 local maxima of each PSM (max
over anchors) at or above ``confident``, each at the PSM-weighted centroid of its
3 × 3 cells, moved into the locale frame by each message's grid pose. Every (CAV
object, RSU object) pair votes its offset into ``bin_m`` bins, at the claimed heading
and turned by each ``yaw_search_deg`` about the CAV's claimed position. Per turn, the
3 × 3 window of bins with the most votes gives a candidate shift (its pairs' mean
offset) whose matches (CAV objects with an RSU object within ``match_m``) are counted
exactly. The claimed pose's count is the best of no shift and of the best window
within ``tolerance_m`` of zero (which absorbs localization error and the sub-100 ms
sense-time spread of moving objects); the best shift's count is the best of the other
candidates (beyond ``tolerance_m`` at the claimed heading, or any turn).

Verdicts (:class:`PoseVerdict`):

* ``consistent``: the claimed pose explains at least ``share`` of the pairs the best
  shift explains;
* ``inconsistent``: a shift beyond ``tolerance_m`` (or a turn) explains at least
  ``min_matches`` shared objects and the claimed pose fewer than ``share`` of them;
* ``unverifiable``: fewer than ``min_matches`` shared objects under any shift (the CAV
  sees nothing the RSU also sees: it cannot be checked, and is not refused).

What it does not catch: a shift smaller than ``tolerance_m``; a lie that keeps an
aliasing pattern aligned (a row of parked cars one spacing over); a CAV whose view
shares fewer than ``min_matches`` objects with the RSU's; a yaw lie small enough that
the shared objects stay within ``match_m`` (at 30 m, about 3°). Measured detection and
false-alarm rates: ``docs/service.md`` ("Pose forgery").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy.ndimage import uniform_filter

from conductor.core.errors import ConfigError
from conductor.perception import codec
from conductor.perception.grid import BevGrid, ground_aligned


class PoseVerdict(Enum):
    CONSISTENT = "consistent"
    INCONSISTENT = "inconsistent"
    UNVERIFIABLE = "unverifiable"


@dataclass(frozen=True)
class PoseCheckConfig:
    # PSM at or above which a local maximum is an object (the realistic world's weights
    # rarely pass 0.5: 12 RSU objects a frame on locale-b, against 34 at 0.3)
    confident: float = 0.3
    search_m: float = 12.0  # translations searched: ± this, per axis
    tolerance_m: float = 1.5  # a best shift this close to zero is the claimed pose
    match_m: float = 1.5  # objects this close after the shift are one object
    bin_m: float = 0.5  # vote bins of the offset search
    min_matches: int = 3  # shared objects a verdict needs
    share: float = 0.5  # the claimed pose must explain this share of the best shift's
    # turns searched besides the claimed heading (each ±, degrees, about the CAV's
    # claimed position), each with its own best translation; () translations only
    yaw_search_deg: tuple[float, ...] = (4.0, 8.0, 12.0)

    def __post_init__(self) -> None:
        for name in ("confident", "share"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 < v <= 1.0):
                raise ConfigError(f"PoseCheckConfig.{name} must lie in (0, 1], got {v}")
        for name in ("search_m", "tolerance_m", "match_m", "bin_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"PoseCheckConfig.{name} must be positive, got {v}")
        if self.tolerance_m >= self.search_m:
            raise ConfigError("PoseCheckConfig.tolerance_m must be below search_m")
        if self.min_matches < 1:
            raise ConfigError("PoseCheckConfig.min_matches must be ≥ 1")
        if not all(math.isfinite(y) and 0.0 < y <= 45.0 for y in self.yaw_search_deg):
            raise ConfigError("PoseCheckConfig.yaw_search_deg: angles in (0, 45] degrees")


@dataclass(frozen=True)
class PoseCheck:
    verdict: PoseVerdict
    claimed_matches: int  # shared objects under the claimed pose (within tolerance)
    best_matches: int  # under the best shift
    best_shift_m: tuple[float, float]  # that shift (x, y), locale frame
    best_turn_deg: float = 0.0  # and turn about the CAV's claimed position


_D = np.mgrid[0:3, 0:3]  # (row, col) offsets of a 3 × 3 patch in the padded map


def objects_of(
    decoded: codec.Decoded, pose: np.ndarray, grid: BevGrid, confident: float
) -> np.ndarray:
    """(n, 2) locale-frame positions of a message's objects (see :func:`objects_in`)."""
    return objects_in(decoded.psm_q.max(axis=0), pose, grid, confident)


def objects_in(psm: np.ndarray, pose: np.ndarray, grid: BevGrid, confident: float) -> np.ndarray:
    """(n, 2) locale-frame positions of the 3 × 3 local maxima ≥ ``confident`` of an
    (H, W) uint8 PSM (probability × 255) on the grid at ``pose`` (ties: every cell of
    a plateau): each the PSM-weighted centroid of its 3 × 3 cells (sub-cell, so two
    maps of one object agree better than a cell)."""
    psm = np.asarray(psm)
    padded = np.pad(psm, 1).astype(np.int32)
    rows, cols = np.nonzero(psm >= min(255, math.ceil(confident * 255.0)))
    if len(rows):
        patch = padded[rows[:, None, None] + _D[0], cols[:, None, None] + _D[1]]  # (n, 3, 3)
        peak = patch.reshape(len(rows), 9).max(axis=1) <= patch[:, 1, 1]
        rows, cols, patch = rows[peak], cols[peak], patch[peak].astype(np.float64)
        weight = patch.sum(axis=(1, 2))
        rc = np.stack(
            [
                cols + (patch * _D[1][None]).sum(axis=(1, 2)) / weight - 1.0,
                rows + (patch * _D[0][None]).sum(axis=(1, 2)) / weight - 1.0,
            ],
            axis=1,
        )
    else:
        rc = np.zeros((0, 2))
    cell, h = grid.out_cell, grid.half_extent
    local = -h + (rc + 0.5) * cell
    frame = ground_aligned(np.asarray(pose, dtype=np.float64))
    return local @ frame[:2, :2].T + frame[:2, 3]


def _turned(objects: np.ndarray, centre: np.ndarray, degrees: np.ndarray) -> np.ndarray:
    """(T, n, 2): ``objects`` turned about ``centre`` by each angle."""
    a = np.radians(degrees)
    c, s = np.cos(a)[:, None], np.sin(a)[:, None]
    x, y = (objects - centre).T
    return np.stack([c * x - s * y, s * x + c * y], axis=-1) + centre


def check_pose(
    rsu_objects: np.ndarray,
    cav_objects: np.ndarray,
    cfg: PoseCheckConfig = PoseCheckConfig(),
    pivot: np.ndarray | None = None,
) -> PoseCheck:
    """The verdict on one CAV's claimed pose from both maps' objects (locale frame);
    ``pivot``: the CAV's claimed position, about which turns are searched (None: its
    objects' centroid). The search is the module's."""
    if len(rsu_objects) == 0 or len(cav_objects) == 0:
        return PoseCheck(PoseVerdict.UNVERIFIABLE, 0, 0, (0.0, 0.0))
    centre = cav_objects.mean(axis=0) if pivot is None else np.asarray(pivot, np.float64)[:2]
    yaws = np.array([0.0, *(v for d in cfg.yaw_search_deg for v in (d, -d))])
    # only the anchor's objects some searched shift and turn can reach
    reach = cfg.search_m + cfg.match_m
    radius = float(np.linalg.norm(cav_objects - centre, axis=1).max())
    reach += math.radians(max(cfg.yaw_search_deg, default=0.0)) * radius
    lo, hi = cav_objects.min(axis=0) - reach, cav_objects.max(axis=0) + reach
    rsu = rsu_objects[((rsu_objects >= lo) & (rsu_objects <= hi)).all(axis=1)]
    if len(rsu) == 0:
        return PoseCheck(PoseVerdict.UNVERIFIABLE, 0, 0, (0.0, 0.0))
    turned = _turned(cav_objects, centre, yaws)  # (T, n, 2)
    offsets = rsu[None, None] - turned[:, :, None]  # (T, n, r, 2)
    t_of = np.broadcast_to(np.arange(len(yaws))[:, None, None], offsets.shape[:3]).ravel()
    offsets = offsets.reshape(-1, 2)
    inside = (np.abs(offsets) <= cfg.search_m).all(axis=1)
    t_of, offsets = t_of[inside], offsets[inside]
    side = 2 * int(math.ceil(cfg.search_m / cfg.bin_m)) + 1
    half = side // 2
    ij = np.clip(np.floor(offsets / cfg.bin_m).astype(np.int64) + half, 0, side - 1)
    flat = (t_of * side + ij[:, 1]) * side + ij[:, 0]
    votes = np.bincount(flat, minlength=len(yaws) * side * side).reshape(len(yaws), side, side)
    window = uniform_filter(votes.astype(np.float64), size=(1, 3, 3), mode="constant")
    centres = (np.arange(side) - half + 0.5) * cfg.bin_m
    near_zero = np.hypot(*np.meshgrid(centres, centres)) <= cfg.tolerance_m  # (row, col)
    # window candidates (turn, row, col): the claimed pose's (inside the tolerance at
    # the claimed heading), then the others (beyond it; each turn's best)
    claimed_w = np.where(near_zero, window[0], -1.0)
    far0 = np.where(near_zero, -1.0, window[0])

    def cell(grid: np.ndarray) -> tuple[int, int]:
        row, col = np.unravel_index(int(np.argmax(grid)), grid.shape)
        return int(row), int(col)

    cands = [(0, *cell(claimed_w)), (0, *cell(far0))]
    cands += [(t, *cell(window[t])) for t in range(1, len(yaws))]
    shifts = np.zeros((len(cands) + 1, 2))  # row 0: no shift at all
    for c, (t, row, col) in enumerate(cands, start=1):
        sel = (t_of == t) & (np.abs(ij[:, 0] - col) <= 1) & (np.abs(ij[:, 1] - row) <= 1)
        if sel.any():
            shifts[c] = offsets[sel].mean(axis=0)
    which = np.array([0, *(t for t, _, _ in cands)])
    moved = turned[which] + shifts[:, None]  # (C, n, 2)
    d2 = ((moved[:, :, None] - rsu[None, None]) ** 2).sum(axis=-1).min(axis=2)
    counts = (d2 <= cfg.match_m**2).sum(axis=1)
    claimed = int(counts[:2].max())
    far_c = 2 + int(np.argmax(counts[2:]))
    far = int(counts[far_c])
    if which[far_c] == 0 and np.hypot(*shifts[far_c]) <= cfg.tolerance_m:
        far = min(far, claimed)  # the far window's pairs collapsed onto the claimed pose
    best = max(claimed, far)
    if best < cfg.min_matches:
        verdict = PoseVerdict.UNVERIFIABLE
    elif far >= cfg.min_matches and claimed < cfg.share * far:
        verdict = PoseVerdict.INCONSISTENT
    else:
        verdict = PoseVerdict.CONSISTENT
    if far <= claimed:
        return PoseCheck(verdict, claimed, best, (0.0, 0.0))
    shift = (float(shifts[far_c][0]), float(shifts[far_c][1]))
    return PoseCheck(verdict, claimed, best, shift, float(yaws[which[far_c]]))
