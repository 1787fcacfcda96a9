import numpy as np
import pytest

from conductor.core.contracts import AgentKind, AgentPose, AgentScan, Frame, GroundTruth, PointCloud
from conductor.core.geometry import pose_matrix
from conductor.sim.stats import RunStats


def _frame(occluded, rsu_points, in_locale):
    m = len(occluded)
    boxes = np.zeros((m, 7), np.float32)
    boxes[:, 0] = np.arange(m) * 10.0
    boxes[:, 3:6] = (4.6, 1.9, 1.55)
    rsu_points = np.asarray(rsu_points, np.int32)
    gt = GroundTruth(
        ids=np.arange(m, dtype=np.int64),
        classes=np.zeros(m, np.int8),
        boxes=boxes,
        velocities=np.zeros((m, 3), np.float32),
        parked=np.ones(m, bool),
        in_locale=np.asarray(in_locale, bool),
        rsu_occluded=np.asarray(occluded, bool),
        rsu_points=rsu_points,
        rsu_occluded_points=rsu_points == 0,
        visible_points=rsu_points[:, None],
    )
    cloud = PointCloud(
        np.zeros((5, 3), np.float32), np.zeros(5, np.float32), np.zeros(5, np.int32), 0.0
    )
    rsu = AgentScan(AgentPose(0, AgentKind.RSU, pose_matrix(0.0, 0.0, 4.5, 0.0)), cloud)
    return Frame(0, 0.0, (rsu,), gt)


def test_stats_count_line_of_sight_occluded_objects_that_the_rsu_still_sees():
    stats = RunStats()
    # four in-locale objects: two flagged occluded, one of them with RSU returns;
    # the fifth (flagged, seen) lies outside the locale and does not count
    stats.add(_frame([True, True, False, False, True], [0, 7, 30, 0, 4], [1, 1, 1, 1, 0]), 0.1)
    stats.add(_frame([True, False], [2, 9], [1, 1]), 0.1)
    s = stats.summary()
    assert s["rsu_occlusion_pct"] == pytest.approx(100.0 * 3 / 6)
    assert s["rsu_occlusion_points_pct"] == pytest.approx(100.0 * 2 / 6)
    assert s["rsu_occluded_seen_pct"] == pytest.approx(100.0 * 2 / 3)
