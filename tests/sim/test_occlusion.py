import numpy as np

from conductor.sim.config import LidarConfig
from conductor.sim.lidar import LidarSensor
from conductor.sim.occlusion import line_of_sight_occluded, segments_blocked

RSU = np.array([0.0, 0.0, 5.0])
TARGET = [20.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]
TRUCK_BETWEEN = [10.0, 0.0, 2.0, 8.0, 2.6, 4.0, 0.0]
TRUCK_ASIDE = [10.0, 8.0, 2.0, 8.0, 2.6, 4.0, 0.0]


def _occluded(boxes):
    boxes = np.asarray(boxes, np.float32)
    return line_of_sight_occluded(RSU, boxes, boxes, np.arange(len(boxes)), 2 / 3)


def test_two_boxes_one_occluder():
    assert list(_occluded([TARGET, TRUCK_BETWEEN])) == [True, False]
    assert list(_occluded([TARGET, TRUCK_ASIDE])) == [False, False]
    assert list(_occluded([TARGET])) == [False]


def test_point_count_definition_agrees_in_the_tiny_world():
    sensor = LidarSensor(
        LidarConfig(channels=64, azimuth_steps=1024, elev_max_deg=0.0, elev_min_deg=-40.0)
    )
    for boxes, expect_hidden in (([TARGET, TRUCK_BETWEEN], True), ([TARGET, TRUCK_ASIDE], False)):
        b = np.asarray(boxes, np.float32)
        hits = sensor.cast(RSU, 0.0, b, np.array([1000, 1001], np.int32), np.random.default_rng(0))
        target_points = int((hits.hit_id == 1000).sum())
        assert (target_points == 0) == expect_hidden


def test_segment_ignores_its_own_box_and_the_sensor_mount():
    boxes = np.array([TARGET, [0.0, 0.0, 2.5, 1.0, 1.0, 6.0, 0.0]], np.float32)  # pole around RSU
    targets = np.array([[20.0, 0.0, 0.8]])
    assert not segments_blocked(RSU, targets, boxes, np.array([0]))[0]
    assert segments_blocked(RSU, targets, boxes, np.array([-1]))[0]
