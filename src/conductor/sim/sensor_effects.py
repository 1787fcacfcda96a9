"""A real LiDAR's effects on the exact ray caster's sweep (``SensorEffectsConfig``).

``SensorEffects.apply(hits, sensor, origin, yaw, rng)`` takes the exact sweep of
:class:`~conductor.sim.lidar.LidarSensor` and returns the sweep a real sensor would
report, with its intensity:

* **reflectivity per instance**: each vehicle has a paint colour drawn from the
  colour shares, its reflectivity drawn around that colour's; each building its own;
  the road surface varies cell by cell. So intensity carries the surface, not the class;
* **received power**: a return is seen with a probability that falls with range and
  grazing incidence and rises with reflectivity (dark cars and far grazing road
  vanish first), plus a small random dropout;
* **mixed pixels**: at a depth edge a beam straddles two surfaces and some rays
  report a range between them (the "veil" behind silhouettes);
* **intensity**: range-compensated reflectivity times the incidence factor, with noise.

Draws are deterministic per (seed, object id): an object keeps its colour all run.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from conductor.sim.config import SensorEffectsConfig
from conductor.sim.ids import FURNITURE_ID_BASE, GROUND_ID, PARKED_ID_BASE
from conductor.sim.lidar import LidarSensor, RayHits
from conductor.sim.locale_map import LocaleMap, carriageway_half_width
from conductor.sim.street_furniture import FURNITURE_KINDS

_TEXTURE = 256  # road cells in the texture table (it repeats every 256 cells)


def _beta(rng: np.random.Generator, mean: float, concentration: float, size=None):
    return rng.beta(mean * concentration, (1.0 - mean) * concentration, size)


class SensorEffects:
    """Applies one :class:`SensorEffectsConfig` (model "realistic") to sweeps."""

    def __init__(
        self, config: SensorEffectsConfig, locale: LocaleMap, seed: np.random.SeedSequence
    ) -> None:
        self.config = config
        self.locale = locale
        self._entropy = seed.entropy
        texture_rng = np.random.default_rng(seed.spawn(1)[0])
        size = (3, _TEXTURE, _TEXTURE)  # asphalt, concrete, paint: one value per cell
        self._ground = np.stack(
            [
                _beta(texture_rng, *config.road_reflectivity, size=size[1:]),
                _beta(texture_rng, *config.sidewalk_reflectivity, size=size[1:]),
                _beta(texture_rng, *config.marking_reflectivity, size=size[1:]),
            ]
        )
        kinds = {
            "trunk": config.bark_reflectivity,
            "canopy": config.vegetation_reflectivity,
            "hedge": config.vegetation_reflectivity,
            "pole": config.metal_reflectivity,
            "sign": config.sign_reflectivity,
            "wall": config.structure_reflectivity,
            "curb": config.sidewalk_reflectivity,
            "pedestrian": config.clothing_reflectivity,
            "cyclist": config.clothing_reflectivity,
        }
        # one texture per furniture kind, rows indexed through _kind_row (hit id − base)
        tables = [_beta(texture_rng, *v, size=(_TEXTURE, _TEXTURE)) for v in kinds.values()]
        self._kind_tables = np.stack(tables)
        self._kind_row = np.full(PARKED_ID_BASE - FURNITURE_ID_BASE, -1, np.int64)
        for row, name in enumerate(kinds):
            self._kind_row[FURNITURE_KINDS[name] - FURNITURE_ID_BASE] = row
        self._lut = np.full(0, np.nan)  # object reflectivity by hit id, grown on demand
        shares = np.asarray(config.paint_shares, np.float64)
        self._paint_p = shares / shares.sum()
        self._reflectivity: dict[int, float] = {}

    # ------------------------------------------------------------------ reflectivity
    def object_reflectivity(self, hit_id: int) -> float:
        """The reflectivity of one object (building or vehicle), fixed for the run."""
        value = self._reflectivity.get(hit_id)
        if value is None:
            cfg = self.config
            rng = np.random.default_rng([int(self._entropy) % 2**63, hit_id])  # type: ignore[arg-type]
            if hit_id < PARKED_ID_BASE:
                value = float(_beta(rng, *cfg.structure_reflectivity))
            else:
                colour = rng.choice(len(self._paint_p), p=self._paint_p)
                mean = cfg.paint_reflectivity[colour]
                value = float(_beta(rng, mean, cfg.paint_concentration))
            self._reflectivity[hit_id] = value
        return value

    def reflectivity(self, hit_id: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """(R,) reflectivity of returns with ids ``hit_id`` at locale ``xy`` (R, 2)."""
        out = np.empty(hit_id.shape, np.float64)
        road = hit_id == GROUND_ID
        cells = np.floor(xy[road] / self.config.road_cell).astype(np.int64) % _TEXTURE
        out[road] = self._ground[self.surface(xy[road]), cells[:, 0], cells[:, 1]]
        clutter = (hit_id >= FURNITURE_ID_BASE) & (hit_id < PARKED_ID_BASE)
        if clutter.any():  # a texture per kind (0.5 m cells); unknown kinds as buildings
            rows = self._kind_row[hit_id[clutter] - FURNITURE_ID_BASE]
            c = np.floor(xy[clutter] / 0.5).astype(np.int64) % _TEXTURE
            known = rows >= 0
            values = np.full(rows.size, self.config.structure_reflectivity[0])
            values[known] = self._kind_tables[rows[known], c[known, 0], c[known, 1]]
            out[clutter] = values
        rest = ~road & ~clutter
        ids = hit_id[rest].astype(np.int64)
        if ids.size:
            top = int(ids.max())
            if top >= self._lut.size:
                grown = np.full(max(top + 1, 2 * self._lut.size), np.nan)
                grown[: self._lut.size] = self._lut
                self._lut = grown
            values = self._lut[ids]
            missing = np.isnan(values)
            if missing.any():
                for i in np.unique(ids[missing]):
                    self._lut[i] = self.object_reflectivity(int(i))
                values = self._lut[ids]
            out[rest] = values
        return out

    def surface(self, xy: np.ndarray) -> np.ndarray:
        """(R,) ground material at locale ``xy``: 0 asphalt, 1 concrete (sidewalks and
        beyond the curb), 2 lane paint (centre and edge lines solid, lane lines dashed
        3 m in 12 m, as US MUTCD long-line markings; none inside the junction box)."""
        geo, locale = self.locale.config, self.locale
        rel = xy - locale.centre[None, :2]
        along = rel @ locale.arms.T  # (R, A)
        arm = np.argmax(along, axis=1)
        a = along[np.arange(len(xy)), arm]
        unit = locale.arms[arm]
        lateral = np.abs(rel[:, 0] * unit[:, 1] - rel[:, 1] * unit[:, 0])
        out = np.where(lateral > carriageway_half_width(geo), 1, 0)
        inside = a <= geo.junction_half
        out[inside] = 0  # the junction box is asphalt
        lanes, width = geo.lanes_per_direction, geo.lane_width
        half = self.config.marking_width / 2
        solid = (np.abs(lateral) < 2 * half) | (np.abs(lateral - lanes * width) < half)
        k = np.round(lateral / width)
        dashed = (k >= 1) & (k < lanes) & (np.abs(lateral - k * width) < half)
        dashed &= np.mod(a, 12.0) < 3.0
        out[(solid | dashed) & ~inside] = 2
        return out

    # ------------------------------------------------------------------ the sweep
    def apply(
        self,
        hits: RayHits,
        sensor: LidarSensor,
        origin: np.ndarray,
        yaw: float,
        rng: np.random.Generator,
    ) -> tuple[RayHits, np.ndarray]:
        """The sweep a real sensor reports, and its (channels, azimuths) intensity."""
        cfg = self.config
        rng_m = hits.range.astype(np.float64)
        hit = rng_m > 0
        idx = np.flatnonzero(hit)
        r = rng_m.reshape(-1)[idx]
        d = sensor.directions.reshape(-1, 3)[idx].astype(np.float64)
        c, s = np.cos(yaw), np.sin(yaw)
        xy = np.stack(
            [
                origin[0] + r * (c * d[:, 0] - s * d[:, 1]),
                origin[1] + r * (s * d[:, 0] + c * d[:, 1]),
            ],
            axis=1,
        )
        ids = hits.hit_id.reshape(-1)[idx]
        rho = self.reflectivity(ids, xy)
        incidence = (
            np.clip(hits.cos_incidence.reshape(-1)[idx], 1e-3, 1.0) ** cfg.incidence_exponent
        )
        # log received power relative to a 10 % target at normal incidence, range_at_10pct
        margin = np.log(rho * incidence / 0.1) - 2.0 * np.log(
            np.maximum(r, 1e-3) / cfg.range_at_10pct
        )
        seen = rng.random(idx.size) < 1.0 / (1.0 + np.exp(-margin / cfg.detection_softness))
        seen &= rng.random(idx.size) >= cfg.random_dropout
        flat = np.zeros(hits.range.size, np.float64)
        flat[idx[seen]] = r[seen]
        out_range = self._mixed_pixels(flat.reshape(hits.range.shape), rng)
        keep = out_range > 0
        intensity = np.zeros(hits.range.size, np.float64)
        intensity[idx] = rho * incidence + rng.normal(0.0, cfg.intensity_noise, idx.size)
        intensity = np.where(keep.reshape(-1), np.clip(intensity, 0.0, 1.0), 0.0)
        new = replace(
            hits,
            range=out_range.astype(np.float32),
            hit_id=np.where(keep, hits.hit_id, 0).astype(np.int32),
            cos_incidence=np.where(keep, hits.cos_incidence, 0.0).astype(np.float32),
        )
        return new, intensity.reshape(hits.range.shape).astype(np.float32)

    def _mixed_pixels(self, ranges: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """At depth edges between azimuth neighbours, some rays report a range
        between the two surfaces (uniformly: the beam's energy splits between them)."""
        cfg = self.config
        if cfg.mixed_pixel_probability == 0:
            return ranges
        out = ranges.copy()
        mixed = rng.random(ranges.shape) < cfg.mixed_pixel_probability
        u = rng.random(ranges.shape)
        for shift in (1, -1):  # an edge on the left, then (if none) on the right
            other = np.roll(ranges, shift, axis=1)
            edge = (ranges > 0) & (other > 0) & (np.abs(other - ranges) > cfg.mixed_pixel_gap)
            pick = edge & mixed
            out = np.where(pick, ranges + u * (other - ranges), out)
            mixed &= ~pick
        return out
