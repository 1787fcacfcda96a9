"""Named simulator presets reproducing the paper's study locales.

* ``locale-a``: dense 4-way junction with low RSU occlusion (paper: Town05,
  mean N = 23, RSU occlusion 9 %).
* ``locale-b``: T junction with curbside parking, parking lots and trucks, so the
  RSU has wide blind spots (paper: Town03, mean N = 12, occlusion 45 %).
* ``sweep``: a family of seeded locales (geometry, density and connectivity drawn
  per locale) whose connectivity distribution matches Multi-V2X (mean 11.3,
  median 10, p95 21, max 33), used for the cross-scale experiments.

Every preset is a :class:`SimConfig` value; the sweep draws one per locale index.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Literal

import numpy as np

from conductor.core.errors import ConfigError
from conductor.sim.config import (
    AsynchronyConfig,
    FurnitureConfig,
    GeometryConfig,
    LocalizationConfig,
    SensorEffectsConfig,
    SimConfig,
    TerrainConfig,
    TrafficConfig,
    VehicleType,
)

LOCALE_A = SimConfig(
    name="locale-a",
    geometry=GeometryConfig(
        junction="4way",
        layout_seed=0,
        rsu_height=5.0,
        parking_occupancy=0.15,
        parked_truck_share=0.0,
    ),
    traffic=TrafficConfig(
        arrival_rate=0.12,
        cav_share=0.55,
        protected_left=False,
        fleet=(
            VehicleType("car", 4.6, 1.9, 1.55, 0.88),
            VehicleType("van", 5.3, 2.05, 2.2, 0.1),
            VehicleType("truck", 8.5, 2.5, 3.6, 0.02),
        ),
    ),
)

LOCALE_B = SimConfig(
    name="locale-b",
    geometry=GeometryConfig(
        junction="T",
        layout_seed=0,
        rotation_deg=0.0,
        rsu_height=4.5,
        parking_occupancy=0.8,
        parked_truck_share=0.2,
        parking_lots=3,
    ),
    traffic=TrafficConfig(arrival_rate=0.09, cav_share=0.6),
)

SWEEP_BASE = SimConfig(name="sweep")

# Sweep calibration: 1 + Gamma(shape, scale) cooperating agents per locale (mean
# 11.3 like Multi-V2X) and the measured vehicles-in-radius per unit arrival rate.
_SWEEP_GAMMA_SHAPE = 8.0
_SWEEP_GAMMA_SCALE = (12.5 - 1.0) / 8.0
_VEHICLES_PER_ARRIVAL = {"4way": 333.0, "T": 215.0}

PRESETS: dict[str, SimConfig] = {"locale-a": LOCALE_A, "locale-b": LOCALE_B}
PRESET_NAMES = ("locale-a", "locale-b", "sweep")
DEFAULT_SWEEP_LOCALES = 32


def preset(name: str) -> SimConfig:
    """The configuration of a single-locale preset."""
    if name == "sweep":
        raise ConfigError("'sweep' is a family of locales: use sweep_locale(index)")
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigError(
            f"unknown preset {name!r}; choose one of: {', '.join(PRESET_NAMES)}"
        ) from None


def sweep_locale(index: int, seed: int = 0) -> SimConfig:
    """The ``index``-th locale of the density sweep (deterministic per seed).

    The density level is drawn from a right-skewed distribution so that, pooled
    over many locales, the number of cooperating agents per frame follows the
    Multi-V2X connectivity distribution.
    """
    if index < 0:
        raise ConfigError(f"sweep locale index must be >= 0, got {index}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, 0x5EEE]))
    junction: Literal["4way", "T"] = "4way" if rng.uniform() < 0.6 else "T"
    # Target connectivity of this locale, then traffic that produces it: vehicles
    # within the locale radius grow about linearly with the arrival rate.
    n_target = float(np.clip(1.0 + rng.gamma(_SWEEP_GAMMA_SHAPE, _SWEEP_GAMMA_SCALE), 4.0, 33.0))
    per_arrival = _VEHICLES_PER_ARRIVAL[junction]
    arrival = float(rng.uniform(0.05, 0.12))
    cav_share = (n_target - 1.0) / (per_arrival * arrival)
    if cav_share > 0.85:
        arrival = min((n_target - 1.0) / (per_arrival * 0.85), 0.13)
    elif cav_share < 0.15:
        arrival = max((n_target - 1.0) / (per_arrival * 0.15), 0.02)
    cav_share = float(np.clip((n_target - 1.0) / (per_arrival * arrival), 0.05, 0.95))
    geometry = GeometryConfig(
        junction=junction,
        rotation_deg=float(rng.uniform(-45.0, 45.0)),
        rsu_height=float(rng.uniform(4.0, 6.0)),
        rsu_corner=int(rng.integers(0, 3)),
        parking_occupancy=float(rng.uniform(0.1, 0.7)),
        parked_truck_share=float(rng.uniform(0.0, 0.2)),
        parking_lots=int(rng.integers(0, 3)),
        junction_half=float(rng.uniform(11.0, 14.0)),
    )
    traffic = TrafficConfig(arrival_rate=arrival, cav_share=cav_share, protected_left=False)
    return replace(SWEEP_BASE, name=f"sweep-{index:03d}", geometry=geometry, traffic=traffic)


# The truer world of issue #19 (docs/decisions/2026-12-17-*.md): realistic sensor with
# the Pandar64's layout (the RSU's pitched 15° down), street furniture, vehicles as
# parts, CAV pose error at the field's 0.2 m / 0.2°, unsynchronised CAV sweeps.
STREET_FURNITURE = FurnitureConfig(
    tree_spacing=12.0,
    light_spacing=30.0,
    signs=True,
    wall_share=0.3,
    curb_height=0.15,
    pedestrians_per_100m=3.0,
    cyclists_per_100m=1.0,
)


# Locale-a's body mix (published sizes): a European residential street's, with no
# pickups, few large SUVs and mid-size vans only (chosen on the dev seeds 500-519,
# docs/decisions/2026-12-20-sizes-and-slopes.md).
RESIDENTIAL_BODIES = (
    ("pickup", 0.0),
    ("large SUV", 0.03),
    ("compact SUV", 0.2),
    ("large van", 0.0),
    ("long van", 0.0),
)


def _realistic_locale_a(config: SimConfig) -> SimConfig:
    """Locale-a's content in the truer world: a residential 4-way (no heavy trucks
    in its through traffic, a residential body mix) with the RSU on a 5.5 m mast arm."""
    fleet = (VehicleType("car", 4.6, 1.9, 1.55, 0.9), VehicleType("van", 5.3, 2.05, 2.2, 0.1))
    return replace(
        config,
        geometry=replace(config.geometry, rsu_height=5.5),
        traffic=replace(config.traffic, fleet=fleet),
        body_shares=RESIDENTIAL_BODIES,
    )


def _realistic_locale_b(config: SimConfig) -> SimConfig:
    """Locale-b's content in the truer world: a commercial T junction, its curbside
    parking near full (95 %) and 30 % of it delivery trucks."""
    geometry = replace(config.geometry, parking_occupancy=0.95, parked_truck_share=0.3)
    return replace(config, geometry=geometry)


# Per-preset content of the truer world, chosen on the dev seeds 500–519 (never on the
# report seeds 400–419) so that the RSU's occlusion stays in the paper's band on every
# seed: vehicles as parts hide less than boxes, street trees hide more
# (docs/decisions/2026-12-17-preset-content.md).
REALISTIC_CONTENT = {"locale-a": _realistic_locale_a, "locale-b": _realistic_locale_b}


def realistic_world(config: SimConfig) -> SimConfig:
    """``config`` in the truer world: the same junction and traffic, except the study
    presets' own content (``REALISTIC_CONTENT``)."""
    content = REALISTIC_CONTENT.get(config.name)
    if content is not None:
        config = content(config)
    return replace(
        config,
        rsu_lidar=replace(config.rsu_lidar, vertical_layout="pandar64"),
        cav_lidar=replace(
            config.cav_lidar, vertical_layout="pandar64", elev_max_deg=14.882, elev_min_deg=-24.897
        ),
        sensor_effects=SensorEffectsConfig(model="realistic"),
        furniture=STREET_FURNITURE,
        vehicle_shapes="detailed",
        vehicle_sizes="published",
        terrain=TerrainConfig(max_grade=0.03),
        localization=LocalizationConfig(sigma_xy=0.2, sigma_yaw_deg=0.2, correlation_s=5.0),
        asynchrony=AsynchronyConfig(sweep_phase_s=0.1),
    )


WORLDS = ("ideal", "realistic")
DEFAULT_WORLD = "realistic"  # what the CLI, the demo and reproduce simulate unless told


def world_of(config: SimConfig) -> str:
    """The world whose sensor a config simulates ("realistic" when its sensor model is
    the realistic one): the shipped perception weights trained on that sensor."""
    return "realistic" if config.sensor_effects.model == "realistic" else "ideal"


def in_world(config: SimConfig, world: str) -> SimConfig:
    """``config`` in the named world: "ideal" (as is) or "realistic" (``realistic_world``)."""
    if world not in WORLDS:
        raise ConfigError(f"unknown world {world!r}: one of {list(WORLDS)}")
    return realistic_world(config) if world == "realistic" else config
