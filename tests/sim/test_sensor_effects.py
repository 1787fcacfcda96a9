"""The realistic sensor layer: reflectivity per instance, received-power dropout,
mixed pixels, incidence, vertical layouts, and the ideal model left unchanged."""

from dataclasses import replace

import numpy as np
import pytest

from conductor.core.errors import ConfigError
from conductor.sim.config import LidarConfig, SensorEffectsConfig
from conductor.sim.ids import GROUND_ID
from conductor.sim.lidar import LidarSensor
from conductor.sim.lidar_layouts import PANDAR64
from conductor.sim.presets import LOCALE_A
from conductor.sim.sensor_effects import SensorEffects
from conductor.sim.simulator import LocaleSimulator

SENSOR = LidarConfig(channels=16, azimuth_steps=720, elev_max_deg=2.0, elev_min_deg=-20.0)
REALISTIC = SensorEffectsConfig(model="realistic")


def _effects(config=REALISTIC, seed=7):
    locale = LocaleSimulator(LOCALE_A, 1, lidar="rsu").locale
    return SensorEffects(config, locale, np.random.SeedSequence(seed))


def _wall_sweep(distance, effects, seed=0, yaw_wall=0.0):
    """A 30 m wide, 10 m high wall ``distance`` ahead, seen from 2 m height."""
    sensor = LidarSensor(replace(SENSOR, range_noise=0.0))
    wall = np.array([[distance + 0.5, 0, 5.0, 1.0, 30.0, 10.0, yaw_wall]], np.float32)
    origin = np.array([0.0, 0.0, 2.0])
    rng = np.random.default_rng(seed)
    hits = sensor.cast(origin, 0.0, wall, np.array([1500], np.int32), rng)
    return hits, effects.apply(hits, sensor, origin, 0.0, rng)


def test_incidence_is_the_cosine_to_the_face_normal():
    sensor = LidarSensor(replace(SENSOR, range_noise=0.0))
    wall = np.array([[20.5, 0, 5.0, 1.0, 30.0, 10.0, 0.0]], np.float32)
    hits = sensor.cast(np.zeros(3) + [0, 0, 2], 0.0, wall, np.array([1500], np.int32),
                       np.random.default_rng(0))  # fmt: skip
    on_wall = hits.hit_id == 1500
    d = sensor.directions[on_wall]
    np.testing.assert_allclose(hits.cos_incidence[on_wall], np.abs(d[:, 0]), rtol=1e-5)
    ground = hits.hit_id == GROUND_ID
    np.testing.assert_allclose(
        hits.cos_incidence[ground], np.abs(sensor.directions[ground][:, 2]), rtol=1e-5
    )


def test_far_dark_surfaces_vanish_first():
    effects = _effects(replace(REALISTIC, paint_reflectivity=(0.05,) * 7))
    kept = []
    for distance in (10.0, 110.0):
        hits, (seen, _) = _wall_sweep(distance, effects)
        wall = hits.hit_id == 1500
        kept.append((seen.hit_id[wall] == 1500).mean())
    assert kept[0] > 0.9 and kept[1] < kept[0] - 0.2
    # a darker object loses more at the same range
    dark = _effects(replace(REALISTIC, paint_reflectivity=(0.05,) * 7))
    bright = _effects(replace(REALISTIC, paint_reflectivity=(0.8,) * 7))
    share = []
    for fx in (dark, bright):
        hits, (seen, _) = _wall_sweep(70.0, fx)
        share.append((seen.hit_id[hits.hit_id == 1500] == 1500).mean())
    assert share[0] < share[1] - 0.2


def test_each_vehicle_keeps_one_reflectivity_and_vehicles_differ():
    effects = _effects()
    values = [effects.object_reflectivity(1000 + k) for k in range(400)]
    assert effects.object_reflectivity(1003) == values[3]  # fixed for the run
    assert _effects().object_reflectivity(1003) == values[3]  # and per seed
    assert _effects(seed=8).object_reflectivity(1003) != values[3]
    values = np.array(values)
    assert values.min() < 0.12 and values.max() > 0.6  # black to white paint
    whites = (values > 0.55).mean()
    assert 0.2 < whites < 0.5  # white is about a third of the fleet


def test_ground_has_asphalt_paint_and_concrete():
    effects = _effects()
    locale = effects.locale
    arm = locale.arms[0]
    normal = np.array([-arm[1], arm[0]])
    along = 40.0 * arm + locale.centre[:2]
    lane_w = locale.config.lane_width
    points = np.stack([along + normal * off for off in (0.0, lane_w / 2, 30.0)])
    np.testing.assert_array_equal(effects.surface(points), [2, 0, 1])
    assert effects.surface(locale.centre[None, :2])[0] == 0  # junction box: asphalt


def test_mixed_pixels_appear_only_at_depth_edges():
    effects = _effects(replace(REALISTIC, mixed_pixel_probability=1.0, random_dropout=0.0))
    ranges = np.zeros((50, 12))
    ranges[:, :6], ranges[:, 6:] = 10.0, 30.0
    out = effects._mixed_pixels(ranges, np.random.default_rng(0))
    changed = np.flatnonzero((out != ranges).any(axis=0))
    np.testing.assert_array_equal(changed, [0, 5, 6, 11])  # both edges (one across the wrap)
    assert ((out >= 10.0) & (out <= 30.0)).all()
    half = replace(REALISTIC, mixed_pixel_probability=0.5)
    share = (_effects(half)._mixed_pixels(ranges, np.random.default_rng(1))[:, 5] != 10).mean()
    assert 0.3 < share < 0.7


def test_ideal_model_is_unchanged_and_realistic_one_is_deterministic():
    a = LocaleSimulator(LOCALE_A, 3).step()
    b = LocaleSimulator(replace(LOCALE_A, sensor_effects=SensorEffectsConfig()), 3).step()
    c = LocaleSimulator(LOCALE_A, 3).step()
    np.testing.assert_array_equal(a.agents[0].cloud.xyz, c.agents[0].cloud.xyz)
    np.testing.assert_array_equal(a.agents[0].cloud.xyz, b.agents[0].cloud.xyz)
    real = replace(LOCALE_A, sensor_effects=REALISTIC)
    r1, r2 = LocaleSimulator(real, 3).step(), LocaleSimulator(real, 3).step()
    np.testing.assert_array_equal(r1.agents[0].cloud.xyz, r2.agents[0].cloud.xyz)
    np.testing.assert_array_equal(r1.agents[0].cloud.intensity, r2.agents[0].cloud.intensity)
    assert len(r1.agents[0].cloud) < len(a.agents[0].cloud)  # some returns are lost


def test_pandar64_layout_and_its_validation():
    cfg = LidarConfig(vertical_layout="pandar64", elev_max_deg=14.882, elev_min_deg=-24.897)
    np.testing.assert_allclose(np.rad2deg(LidarSensor(cfg).elevations), PANDAR64, atol=1e-9)
    rsu = LidarSensor(replace(cfg, elev_max_deg=0.0, elev_min_deg=-40.0)).elevations
    assert np.rad2deg(rsu[0]) == pytest.approx(0.0) and np.rad2deg(rsu[-1]) == pytest.approx(-40)
    gaps = -np.diff(np.rad2deg(rsu))
    assert gaps.max() > 10 * gaps.min()  # the dense band survives the mapping
    with pytest.raises(ConfigError, match="64 channels"):
        LidarConfig(vertical_layout="pandar64", channels=32)
    with pytest.raises(ConfigError, match="vertical_layout"):
        LidarConfig(vertical_layout="hdl")
    with pytest.raises(ConfigError):
        SensorEffectsConfig(model="noisy")  # type: ignore[arg-type]
