"""Vehicles made of parts: inside their ground-truth box, lower at hood and trunk,
never occluding themselves."""

from dataclasses import replace

import numpy as np

from conductor.core.contracts import ObjectClass
from conductor.core.geometry import bev_corners
from conductor.sim.config import LidarConfig
from conductor.sim.lidar import LidarSensor
from conductor.sim.occlusion import line_of_sight_occluded
from conductor.sim.presets import LOCALE_A
from conductor.sim.simulator import LocaleSimulator
from conductor.sim.vehicle_shapes import detailed_shapes


def _inside(parts, box, eps=1e-4):
    """Every corner of every part lies within the box."""
    c, s = np.cos(box[6]), np.sin(box[6])
    pts = bev_corners(parts.astype(np.float64)).reshape(-1, 2) - box[:2]
    lx, ly = c * pts[:, 0] + s * pts[:, 1], -s * pts[:, 0] + c * pts[:, 1]
    flat = (np.abs(lx) <= box[3] / 2 + eps).all() and (np.abs(ly) <= box[4] / 2 + eps).all()
    lo = parts[:, 2] - parts[:, 5] / 2 >= box[2] - box[5] / 2 - eps
    hi = parts[:, 2] + parts[:, 5] / 2 <= box[2] + box[5] / 2 + eps
    return flat and lo.all() and hi.all()


def test_parts_fill_their_box_and_keep_its_extremes():
    boxes = np.array(
        [[3, 4, 0.78, 4.6, 1.9, 1.55, 0.4], [10, -2, 1.1, 5.3, 2.0, 2.2, -1.0],
         [0, 0, 1.8, 8.5, 2.5, 3.6, 2.0], [5, 5, 0.9, 0.6, 0.6, 1.8, 0.0]], np.float32,
    )  # fmt: skip
    classes = np.array([ObjectClass.CAR, ObjectClass.VAN, ObjectClass.TRUCK,
                        ObjectClass.PEDESTRIAN], np.int8)  # fmt: skip
    parts, owner = detailed_shapes(boxes, classes)
    np.testing.assert_array_equal(owner, [0, 0, 1, 1, 2, 2, 3])
    for row, box in enumerate(boxes):
        mine = parts[owner == row]
        assert _inside(mine, box)
        top = (mine[:, 2] + mine[:, 5] / 2).max()
        assert abs(top - (box[2] + box[5] / 2)) < 1e-5  # the roof is where the box says
    np.testing.assert_array_equal(parts[owner == 3][0], boxes[3])  # one box stays one box


def test_a_ray_over_a_car_body_beside_its_cabin_reaches_what_is_behind():
    sensor = LidarSensor(LidarConfig(channels=1, azimuth_steps=360, elev_max_deg=0.001,
                                     elev_min_deg=0.0, range_noise=0.0))  # fmt: skip
    car = np.array([[10.0, 0, 0.775, 4.6, 1.9, 1.55, 0.0]], np.float32)
    wall = np.array([[20.0, 0.9, 2.0, 0.5, 10, 4, 0.0]], np.float32)
    # a level ray 1.2 m high, 0.9 m off the car's axis: inside its box (half width
    # 0.95, 1.55 m tall), above its body (0.78 m) and beside its cabin (half width 0.84)
    origin = np.array([0.0, 0.9, 1.2])
    rng = np.random.default_rng(0)
    for shapes, hit in (("box", 1001), ("detailed", 1002)):
        boxes, owner = (car, np.arange(1)) if shapes == "box" else detailed_shapes(car, [0])
        scene = np.concatenate([boxes, wall])
        ids = np.concatenate([np.full(len(boxes), 1001), [1002]]).astype(np.int32)
        hits = sensor.cast(origin, 0.0, scene, ids, rng)
        assert hits.hit_id[0, 0] == hit, shapes


def test_detailed_vehicles_in_the_simulator():
    config = replace(LOCALE_A, vehicle_shapes="detailed")
    a, b = LocaleSimulator(LOCALE_A, 6).step(), LocaleSimulator(config, 6).step()
    np.testing.assert_array_equal(a.gt.ids, b.gt.ids)
    np.testing.assert_array_equal(a.gt.boxes, b.gt.boxes)  # the ground truth is the box
    assert b.gt.rsu_occluded.sum() <= a.gt.rsu_occluded.sum()  # cars hide less
    for scan in b.agents[1:]:  # no CAV sees itself
        assert scan.agent.agent_id not in scan.cloud.hit_id
    # an object never occludes itself, whatever its parts
    parts, owner = detailed_shapes(b.gt.boxes, b.gt.classes)
    alone = line_of_sight_occluded(np.array([0.0, 0.0, 5.0]), b.gt.boxes[:1], parts[owner == 0],
                                   np.array([0]), 0.5, owner[owner == 0])  # fmt: skip
    assert not alone[0]
