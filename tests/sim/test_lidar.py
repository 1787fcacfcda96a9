import numpy as np
import pytest

from conductor.sim.config import LidarConfig
from conductor.sim.ids import GROUND_ID
from conductor.sim.lidar import LidarSensor

NO_NOISE = LidarConfig(
    channels=9,
    azimuth_steps=360,
    elev_max_deg=4.0,
    elev_min_deg=-4.0,
    range_noise=0.0,
    max_range=120.0,
)


def _cast(sensor, origin, yaw, boxes, ids=None, seed=0):
    boxes = np.asarray(boxes, np.float32).reshape(-1, 7)
    ids = np.arange(100, 100 + len(boxes), dtype=np.int32) if ids is None else ids
    return sensor.cast(np.asarray(origin, float), yaw, boxes, ids, np.random.default_rng(seed))


def test_one_box_ranges_and_ids():
    sensor = LidarSensor(NO_NOISE)
    # Box face at x = 18 m, 2 m wide, from z = 0 to 4 m; sensor at 2 m height.
    hits = _cast(sensor, (0, 0, 2.0), 0.0, [[20.0, 0.0, 2.0, 4.0, 2.0, 4.0, 0.0]])
    az = sensor.azimuths
    elev = sensor.elevations
    front = np.nonzero(np.abs(np.tan(az)) * 18.0 < 0.999)[0]
    front = front[np.cos(az[front]) > 0]
    assert front.size > 0
    for c in front:
        for r, e in enumerate(elev):
            expected = 18.0 / (np.cos(e) * np.cos(az[c]))
            z = 2.0 + expected * np.sin(e)
            if 0.0 < z < 4.0:
                assert hits.hit_id[r, c] == 100
                assert hits.range[r, c] == pytest.approx(expected, rel=1e-5)
    # Rays that hit the box never report anything past its far face.
    box_rays = hits.hit_id == 100
    assert np.all(hits.range[box_rays] <= 22.0 / np.cos(np.deg2rad(4.0)) + 1e-3)
    # Nothing behind the sensor, nothing upward from a sensor above nothing.
    behind = np.cos(az) < 0
    upward = elev > 0
    assert np.all(hits.range[np.ix_(upward, behind)] == 0)


def test_ground_plane_ranges():
    sensor = LidarSensor(NO_NOISE)
    hits = _cast(sensor, (0, 0, 3.0), 0.0, np.zeros((0, 7)))
    for r, e in enumerate(sensor.elevations):
        if e < -1e-9 and 3.0 / -np.sin(e) <= 120.0:
            assert np.all(hits.hit_id[r] == GROUND_ID)
            np.testing.assert_allclose(hits.range[r], 3.0 / -np.sin(e), rtol=1e-5)
        else:
            assert np.all(hits.range[r] == 0)


def test_box_behind_sensor_across_the_azimuth_seam():
    sensor = LidarSensor(NO_NOISE)
    hits = _cast(sensor, (0, 0, 1.0), 0.0, [[-10.0, 0.0, 1.0, 2.0, 4.0, 2.0, 0.0]])
    cols = np.nonzero((hits.hit_id == 100).any(axis=0))[0]
    assert cols.size > 0
    assert np.all(np.cos(sensor.azimuths[cols]) < 0)  # only rays pointing to -x
    assert hits.range[4, 180] == pytest.approx(9.0, rel=1e-5)  # azimuth pi, elevation 0


def test_sensor_yaw_rotates_the_scan():
    sensor = LidarSensor(NO_NOISE)
    box = [[0.0, 15.0, 1.0, 2.0, 2.0, 2.0, 0.3]]
    a = _cast(sensor, (0, 0, 1.0), 0.0, box)
    b = _cast(sensor, (0, 0, 1.0), np.pi / 2, box)  # now the box is straight ahead
    np.testing.assert_allclose(np.roll(b.range, 90, axis=1), a.range, atol=1e-4)


def test_nearest_box_wins_and_noise_is_seeded():
    cfg = LidarConfig(channels=9, azimuth_steps=360, elev_max_deg=4.0, elev_min_deg=-4.0)
    sensor = LidarSensor(cfg)
    boxes = [[10.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.0], [20.0, 0.0, 1.0, 2.0, 6.0, 4.0, 0.0]]
    a = _cast(sensor, (0, 0, 1.0), 0.0, boxes, seed=3)
    b = _cast(sensor, (0, 0, 1.0), 0.0, boxes, seed=3)
    np.testing.assert_array_equal(a.range, b.range)
    assert a.hit_id[4, 0] == 100
    assert a.range[4, 0] == pytest.approx(9.0, abs=0.1)


def test_to_cloud_points_lie_on_rays():
    sensor = LidarSensor(NO_NOISE)
    hits = _cast(sensor, (0, 0, 2.0), 0.0, [[20.0, 0.0, 2.0, 4.0, 2.0, 4.0, 0.0]])
    cloud = sensor.to_cloud(hits, 0.5, np.zeros(hits.range.shape, np.float32))
    assert len(cloud) == int((hits.range > 0).sum())
    np.testing.assert_allclose(
        np.linalg.norm(cloud.xyz, axis=1), hits.range.reshape(-1)[cloud.ray_index], rtol=1e-5
    )
    rebuilt = sensor.from_ranges(
        cloud.ray_index, np.linalg.norm(cloud.xyz, axis=1), cloud.hit_id, cloud.intensity, 0.5
    )
    np.testing.assert_allclose(rebuilt.xyz, cloud.xyz, atol=1e-4)
