import numpy as np
import pytest

from conductor.core.contracts import (
    AgentKind,
    AgentPose,
    Detections,
    FeatureMessage,
    Forecast,
    PointCloud,
    StageTimings,
    Tracks,
    WorldModel,
)
from conductor.core.errors import ContractError
from conductor.core.geometry import pose_matrix


def _cloud(n=3):
    return PointCloud(
        np.zeros((n, 3), np.float32), np.zeros(n, np.float32), np.zeros(n, np.int32), 0.0
    )


def test_point_cloud_defaults_ray_index_unknown():
    cloud = _cloud(4)
    assert len(cloud) == 4
    np.testing.assert_array_equal(cloud.ray_index, -1)


@pytest.mark.parametrize(
    "xyz, intensity, hit",
    [
        (np.zeros((3, 2), np.float32), np.zeros(3, np.float32), np.zeros(3, np.int32)),
        (np.zeros((3, 3), np.float64), np.zeros(3, np.float32), np.zeros(3, np.int32)),
        (np.full((3, 3), np.nan, np.float32), np.zeros(3, np.float32), np.zeros(3, np.int32)),
        (np.zeros((3, 3), np.float32), np.zeros(2, np.float32), np.zeros(3, np.int32)),
    ],
)
def test_point_cloud_rejects_bad_arrays(xyz, intensity, hit):
    with pytest.raises(ContractError):
        PointCloud(xyz, intensity, hit, 0.0)


def test_agent_pose_rejects_non_rigid():
    bad = pose_matrix(0, 0, 0, 0.0)
    bad[0, 0] = 2.0
    with pytest.raises(ContractError, match="rotation"):
        AgentPose(1, AgentKind.CAV, bad)
    nan = pose_matrix(0, 0, 0, 0.0)
    nan[0, 3] = np.nan
    with pytest.raises(ContractError, match="NaN"):
        AgentPose(1, AgentKind.CAV, nan)


def test_detections_and_tracks_shapes():
    det = Detections(
        np.zeros((2, 7), np.float32), np.ones(2, np.float32), np.zeros(2, np.int8), 1.0
    )
    assert len(det) == 2
    with pytest.raises(ContractError):
        Detections(np.zeros((2, 6), np.float32), np.ones(2, np.float32), np.zeros(2, np.int8), 1.0)
    tracks = Tracks(
        ids=np.arange(2, dtype=np.int64),
        boxes=np.zeros((2, 7), np.float32),
        velocities=np.zeros((2, 3), np.float32),
        position_var=np.zeros(2, np.float32),
        ages=np.zeros(2, np.int32),
        hits=np.zeros(2, np.int32),
        last_observed=np.zeros(2),
    )
    assert tracks.labels.shape == (2,)
    assert tracks.scores.shape == (0,)  # no confidence: unknown, not zero
    fields = {f: getattr(tracks, f) for f in tracks.__dataclass_fields__}
    with pytest.raises(ContractError, match="3 scores for 2 tracks"):
        Tracks(**{**fields, "scores": np.full(3, 0.5, np.float32)})
    with pytest.raises(ContractError, match="in \\[0, 1\\]"):
        Tracks(**{**fields, "scores": np.array([0.5, 1.5], np.float32)})
    with pytest.raises(ContractError, match="NaN"):
        Tracks(**{**fields, "scores": np.array([0.5, np.nan], np.float32)})
    forecast = Forecast(
        np.arange(2, dtype=np.int64),
        np.zeros((2, 6, 50, 2), np.float32),
        np.full((2, 6), 1 / 6, np.float32),
        np.zeros(2, np.int8),
        t_origin=1.0,
    )
    world = WorldModel(1.0, 1.2, tracks, forecast, 0, np.array([0], np.int64))
    assert world.k_cav == 0
    with pytest.raises(ContractError):
        WorldModel(1.0, 0.5, tracks, forecast, 0, np.array([0], np.int64))


def test_stage_timings_total():
    assert StageTimings(fuse=10.0, detect=5.0, overhead=1.0).total == pytest.approx(16.0)


@pytest.mark.parametrize(
    "agent_id, kind, t",
    [
        ("x", AgentKind.CAV, 0.0),
        (None, AgentKind.CAV, 0.0),
        (True, AgentKind.CAV, 0.0),
        (2**70, AgentKind.CAV, 0.0),
        (-1, AgentKind.CAV, 0.0),
        (3, 7, 0.0),
        (3, "CAV", 0.0),
        (3, AgentKind.CAV, float("nan")),
        (3, AgentKind.CAV, "0.0"),
    ],
)
def test_feature_message_validates_id_kind_and_time(agent_id, kind, t):
    with pytest.raises(ContractError):
        FeatureMessage(agent_id, kind, t, np.eye(4), b"")


def test_feature_message_freezes_what_it_checked():
    pose = pose_matrix(1.0, 2.0, 1.8, 0.3)
    payload = bytearray(b"abc")
    msg = FeatureMessage(np.int64(4), 1, 2, pose, payload)
    assert type(msg.agent_id) is int and msg.kind is AgentKind.CAV and msg.t_sense == 2.0
    pose[0, 3] = np.nan  # the caller's array changes; the message's does not
    payload[0] = 0
    assert np.isfinite(msg.pose).all() and msg.payload == b"abc"
    with pytest.raises(ValueError):
        msg.pose[0, 3] = 5.0


def test_stage_contracts_hand_out_read_only_arrays():
    """A consumer cannot change, through a contract, what the next stage sees; the
    producer's own arrays stay writable."""
    boxes = np.zeros((2, 7), np.float32)
    det = Detections(boxes, np.ones(2, np.float32), np.zeros(2, np.int8), 1.0)
    tracks = Tracks(
        np.arange(2, dtype=np.int64), boxes, np.zeros((2, 3), np.float32),
        np.zeros(2, np.float32), np.zeros(2, np.int32), np.zeros(2, np.int32), np.zeros(2),
    )  # fmt: skip
    traj = np.zeros((2, 6, 5, 2), np.float32)
    forecast = Forecast(
        tracks.ids, traj, np.full((2, 6), 1 / 6, np.float32), np.zeros(2, np.int8), 1.0
    )
    world = WorldModel(1.0, 1.2, tracks, forecast, 0, np.array([0], np.int64))
    cloud = _cloud()
    for array in (det.boxes, tracks.boxes, tracks.labels, forecast.trajectories,
                  world.selected_ids, cloud.xyz, cloud.ray_index):  # fmt: skip
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1
    boxes[0, 0] = 3.0  # the producer's array is still its own to write
    traj[0, 0, 0, 0] = 4.0
    assert det.boxes[0, 0] == 3.0 and forecast.trajectories[0, 0, 0, 0] == 4.0
