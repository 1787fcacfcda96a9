"""Pedestrians and cyclists as moving distractors (``FurnitureConfig``): not targets.

They walk the sidewalks (1.0–1.6 m/s, 0.5 × 0.5 × 1.75 m) and ride a cycle track at
the sidewalk's road edge (4–6 m/s, 1.8 × 0.6 × 1.7 m), back and forth along each
arm between the corner and the end of the locale, each at its own speed and lateral
offset. They block rays and sight lines and return clutter; no ground-truth object
is one of them (the detector's classes are vehicles), so a box on one is a false
positive. Positions are a function of time (``boxes(t)``), so an unsynchronised
sweep sees them where they were at its own time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from conductor.sim.config import FurnitureConfig
from conductor.sim.locale_map import LocaleMap, carriageway_half_width
from conductor.sim.street_furniture import FURNITURE_KINDS


@dataclass(frozen=True)
class Walkers:
    """Every walker and rider of a locale; ``boxes(t)`` and ``velocities(t)``."""

    base: np.ndarray  # (W, 2) the arm's point at along = 0, plus the lateral offset
    direction: np.ndarray  # (W, 2) unit vector along the arm
    start: float
    length: float
    phase: np.ndarray  # (W,) distance travelled at t = 0, metres
    speed: np.ndarray  # (W,)
    size: np.ndarray  # (W, 3) length, width, height
    ids: np.ndarray  # (W,) kind ids
    z0: float = 0.0  # the ground they move on (the raised sidewalk)

    def _along(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position along the walk (a triangle wave: there and back) and its sign."""
        travelled = self.phase + self.speed * t
        cycle = np.mod(travelled, 2 * self.length)
        forward = cycle < self.length
        return self.start + np.where(forward, cycle, 2 * self.length - cycle), forward

    def boxes(self, t: float) -> np.ndarray:
        if len(self.ids) == 0:
            return np.zeros((0, 7), np.float32)
        along, forward = self._along(t)
        xy = self.base + self.direction * along[:, None]
        heading = np.arctan2(self.direction[:, 1], self.direction[:, 0]) + np.where(
            forward, 0, np.pi
        )
        out = np.zeros((len(self.ids), 7))
        out[:, :2], out[:, 2] = xy, self.z0 + self.size[:, 2] / 2
        out[:, 3:6], out[:, 6] = self.size, heading
        return out.astype(np.float32)

    def velocities(self, t: float) -> np.ndarray:
        if len(self.ids) == 0:
            return np.zeros((0, 3), np.float32)
        _, forward = self._along(t)
        v = self.direction * (self.speed * np.where(forward, 1.0, -1.0))[:, None]
        return np.concatenate([v, np.zeros((len(v), 1))], axis=1).astype(np.float32)


def build_walkers(locale: LocaleMap, config: FurnitureConfig, rng: np.random.Generator) -> Walkers:
    geo = locale.config
    curb = carriageway_half_width(geo)
    start = geo.junction_half + 2.0
    length = max(min(geo.arm_length, geo.locale_radius + 30.0) - start, 1.0)
    rows: list[tuple[np.ndarray, np.ndarray, float, float, tuple[float, float, float], int]] = []
    kinds = (
        ("pedestrian", config.pedestrians_per_100m, (1.0, 1.6), (0.5, 0.5, 1.75), (1.0, 0.6)),
        ("cyclist", config.cyclists_per_100m, (4.0, 6.0), (1.8, 0.6, 1.7), (0.5, 0.0)),
    )
    for arm in locale.arms:
        normal = np.array([-arm[1], arm[0]])
        for side in (1.0, -1.0):
            for kind, density, speeds, size, (offset, spread) in kinds:
                for _ in range(rng.poisson(density * length / 100.0)):
                    lateral = (
                        curb + offset + rng.uniform(0.0, max(geo.sidewalk - 1.2, 0.0) * spread)
                    )
                    base = locale.centre[:2] + normal * side * lateral
                    rows.append((base, arm, rng.uniform(0, 2 * length), rng.uniform(*speeds),
                                 size, FURNITURE_KINDS[kind]))  # fmt: skip
    if not rows:
        empty = np.zeros((0, 2))
        return Walkers(empty, empty, start, length, np.zeros(0), np.zeros(0),
                       np.zeros((0, 3)), np.zeros(0, np.int32), config.curb_height)  # fmt: skip
    return Walkers(
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        start,
        length,
        np.array([r[2] for r in rows]),
        np.array([r[3] for r in rows]),
        np.array([r[4] for r in rows]),
        np.array([r[5] for r in rows], np.int32),
        config.curb_height,
    )
