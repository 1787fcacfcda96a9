"""Trees and street furniture along a locale's sidewalks (``FurnitureConfig``).

``build_furniture(locale, config, rng)`` returns static boxes (locale frame) and the
hit id of each box's kind (``FURNITURE_KINDS``). They block rays and sight lines
like buildings do, so the RSU's blind spots also come from what lines real streets,
and their returns are clutter a detector must not call a vehicle. They are not
ground-truth objects.

Sizes (metres): a street tree is a 0.4 m trunk to 3 m and a 5 × 5 × 4 m canopy above
it (urban street trees: canopy 4–8 m across, clear trunk ≥ 2.5 m over sidewalks);
a street light a 0.25 m pole 8 m tall (typical 6–10 m, 25–40 m apart); a sign a
0.1 m post with a 0.75 m plate whose bottom is at 2.1 m (MUTCD: ≥ 2.1 m over
sidewalks); walls 0.3 m thick and 1.2 m high, hedges 0.8 m thick and 1.5 m high, in
6–20 m runs at the back of the sidewalk; sidewalks raised by a 0.15 m curb (US and EU
practice: 0.10–0.20 m), as slabs from the corner outwards (the junction box and the
crossings stay at road level).
"""

from __future__ import annotations

import numpy as np

from conductor.sim.config import FurnitureConfig
from conductor.sim.ids import FURNITURE_ID_BASE
from conductor.sim.locale_map import LocaleMap, carriageway_half_width

_CURB_PIECE = 10.0

FURNITURE_KINDS = {
    "trunk": FURNITURE_ID_BASE,
    "canopy": FURNITURE_ID_BASE + 1,
    "pole": FURNITURE_ID_BASE + 2,
    "sign": FURNITURE_ID_BASE + 3,
    "wall": FURNITURE_ID_BASE + 4,
    "hedge": FURNITURE_ID_BASE + 5,
    "curb": FURNITURE_ID_BASE + 6,  # the raised sidewalk, concrete
    "pedestrian": FURNITURE_ID_BASE + 7,  # moving distractors (sim.walkers)
    "cyclist": FURNITURE_ID_BASE + 8,
}


def build_furniture(
    locale: LocaleMap, config: FurnitureConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(F, 7) float32 boxes and (F,) int32 kind ids; empty when ``config`` asks for none."""
    geo = locale.config
    boxes: list[list[float]] = []
    ids: list[int] = []

    def add(kind: str, xy: np.ndarray, z0: float, size: tuple[float, float, float], yaw: float):
        length, width, height = size
        boxes.append([xy[0], xy[1], z0 + height / 2, length, width, height, yaw])
        ids.append(FURNITURE_KINDS[kind])

    curb = carriageway_half_width(geo)
    start = geo.junction_half + 4.0  # leave the corner and the crossing free
    end = min(geo.arm_length, geo.locale_radius + 30.0)
    for arm in locale.arms:
        normal = np.array([-arm[1], arm[0]])
        yaw = float(np.arctan2(arm[1], arm[0]))
        for side in (1.0, -1.0):
            across = normal * side

            def at(along: float, offset: float, arm=arm, across=across) -> np.ndarray:
                return locale.centre[:2] + arm * along + across * (curb + offset)

            if config.tree_spacing:
                for a in _positions(start, end, config.tree_spacing, rng):
                    add("trunk", at(a, 1.0), 0.0, (0.4, 0.4, 3.0), yaw)
                    add("canopy", at(a, 1.0), 3.0, (5.0, 5.0, 4.0), yaw)
            if config.light_spacing:
                for a in _positions(start, end, config.light_spacing, rng):
                    add("pole", at(a, 0.5), 0.0, (0.25, 0.25, 8.0), yaw)
            if config.wall_share:
                back = geo.sidewalk - 0.6
                a = start
                while a < end:
                    run = rng.uniform(6.0, 20.0)
                    if rng.uniform() < config.wall_share:
                        hedge = rng.uniform() < config.hedge_share
                        size = (run, 0.8, 1.5) if hedge else (run, 0.3, 1.2)
                        add("hedge" if hedge else "wall", at(a + run / 2, back), 0.0, size, yaw)
                    a += run + rng.uniform(2.0, 6.0)
        if config.curb_height:  # each sidewalk as slabs raised by the curb's height, in
            # 10 m pieces: a long box's angular footprint spans most of a sweep's rays
            pieces = max(int(np.ceil((end - start) / _CURB_PIECE)), 1)
            piece = (end - start) / pieces
            for side in (1.0, -1.0):
                for k in range(pieces):
                    xy = (locale.centre[:2] + arm * (start + (k + 0.5) * piece)
                          + normal * side * (curb + geo.sidewalk / 2))  # fmt: skip
                    add("curb", xy, 0.0, (piece, geo.sidewalk, config.curb_height), yaw)
        if config.signs:  # right of the approach (its lanes lie on +normal), at the stop line
            xy = locale.centre[:2] + arm * (geo.junction_half + 1.5) + normal * (curb + 0.5)
            add("sign", xy, 0.0, (0.1, 0.1, 2.85), yaw)
            add("sign", xy, 2.1, (0.05, 0.75, 0.75), yaw)
    if not boxes:
        return np.zeros((0, 7), np.float32), np.zeros(0, np.int32)
    return np.asarray(boxes, np.float32), np.asarray(ids, np.int32)


def _positions(start: float, end: float, spacing: float, rng: np.random.Generator) -> list[float]:
    """Distances along a sidewalk, ``spacing`` apart ±20 %, from a random phase."""
    out, a = [], start + rng.uniform(0.0, spacing)
    while a < end:
        out.append(a)
        a += spacing * rng.uniform(0.8, 1.2)
    return out
