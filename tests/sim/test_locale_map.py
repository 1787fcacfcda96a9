import numpy as np
import pytest

from conductor.core.errors import ConfigError
from conductor.core.geometry import bev_iou
from conductor.sim.config import GeometryConfig
from conductor.sim.locale_map import build_locale


@pytest.mark.parametrize("junction, arms, movements", [("4way", 4, 16), ("T", 3, 8)])
def test_layout(junction, arms, movements):
    locale = build_locale(
        GeometryConfig(junction=junction, parking_lots=2), np.random.default_rng(0)
    )
    assert len(locale.arms) == arms
    assert len(locale.movements) == movements
    # The RSU pole (locale origin) stands on the curb, off every lane.
    for lane in locale.lanes:
        assert np.min(np.linalg.norm(lane.polyline, axis=1)) > 2.0
    # Parked vehicles never overlap buildings or each other.
    assert bev_iou(locale.parked, locale.structures).max(initial=0.0) == 0.0
    iou = bev_iou(locale.parked, locale.parked)
    np.fill_diagonal(iou, 0.0)
    assert iou.max(initial=0.0) == 0.0
    # Parked vehicles and buildings stay clear of the lanes.
    lane_pts = np.concatenate([ln.polyline for ln in locale.lanes])
    for box in np.concatenate([locale.parked, locale.structures]):
        d = np.hypot(*(lane_pts - box[:2]).T)
        assert d.min() > min(box[3], box[4]) / 2


def test_connectors_join_lanes_smoothly():
    locale = build_locale(GeometryConfig(), np.random.default_rng(0))
    for m in locale.movements:
        a, c, e = (locale.lanes[i].polyline for i in m.lanes)
        np.testing.assert_allclose(a[-1], c[0])
        np.testing.assert_allclose(c[-1], e[0])


def test_rotation_moves_arms():
    locale = build_locale(GeometryConfig(rotation_deg=30.0), np.random.default_rng(0))
    assert np.degrees(np.arctan2(locale.arms[0, 1], locale.arms[0, 0])) == pytest.approx(30.0)


def test_invalid_geometry():
    with pytest.raises(ConfigError):
        GeometryConfig(rsu_height=12.0)
    with pytest.raises(ConfigError):
        GeometryConfig(junction_half=5.0)
