import numpy as np

from conductor.core.contracts import PredictionSource, Tracks
from conductor.prediction.simple import constant_velocity, is_stationary, stationary


def _tracks(vel):
    n = len(vel)
    boxes = np.zeros((n, 7), np.float32)
    boxes[:, 0] = np.arange(n) * 10.0
    boxes[:, 3:6] = (4.5, 1.9, 1.6)
    v = np.zeros((n, 3), np.float32)
    v[:, :2] = vel
    return Tracks(
        np.arange(n, dtype=np.int64),
        boxes,
        v,
        np.zeros(n, np.float32),
        np.ones(n, np.int32),
        np.ones(n, np.int32),
        np.zeros(n),
    )


def test_constant_velocity_shapes_units_and_straightness():
    tracks = _tracks([[10.0, 0.0], [0.0, -5.0]])
    f = constant_velocity(tracks, t_origin=2.0)
    assert f.trajectories.shape == (2, 1, 50, 2) and f.dt == 0.1
    np.testing.assert_allclose(f.trajectories[0, 0, 9], [10.0, 0.0], atol=1e-5)  # 1 s at 10 m/s
    np.testing.assert_allclose(f.trajectories[0, 0, -1], [50.0, 0.0], atol=1e-4)  # 5 s
    np.testing.assert_allclose(f.trajectories[1, 0, :, 0], 10.0)  # straight line
    assert np.all(f.source == PredictionSource.LINEAR) and np.all(f.probabilities == 1.0)


def test_stopped_agent_predicted_stationary():
    tracks = _tracks([[0.5, 0.2], [12.0, 0.0]])
    assert is_stationary(tracks).tolist() == [True, False]
    f = stationary(tracks, t_origin=0.0)
    np.testing.assert_allclose(f.trajectories[0, 0], np.repeat(tracks.boxes[:1, :2], 50, 0))
    assert np.all(f.source == PredictionSource.STATIONARY)
