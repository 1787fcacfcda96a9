import numpy as np

from conductor.core.contracts import Tracks
from conductor.prediction.data import (
    FUTURE,
    HISTORY,
    agent_features,
    from_agent_frame,
    make_batch,
    record_log,
    sample_index,
    to_agent_frame,
)
from conductor.prediction.predictor import history_states


def test_agent_frame_round_trip():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-50, 50, (20, 2))
    origin = np.array([3.0, -7.0, 2.1])
    np.testing.assert_allclose(from_agent_frame(to_agent_frame(xy, origin), origin), xy, atol=1e-9)
    ahead = from_agent_frame(np.array([[5.0, 0.0]]), origin)[0]
    np.testing.assert_allclose(ahead - origin[:2], 5 * np.array([np.cos(2.1), np.sin(2.1)]))


def test_samples_from_a_logged_run(tiny_config):
    log = record_log(tiny_config, 0, 8.0)
    assert log.states.shape[0] == 80 and log.valid.any()
    idx = sample_index(log, stride=5)
    assert len(idx) > 0
    batch = make_batch([log], [(0, int(f), int(c)) for f, c in idx[:8]])
    assert batch.target.shape == (8, HISTORY, 9) and batch.future.shape == (8, FUTURE, 2)
    # The current step is the origin: position 0, heading along +x.
    np.testing.assert_allclose(batch.target[:, -1, :2], 0.0, atol=1e-5)
    np.testing.assert_allclose(batch.target[:, -1, 2], 1.0, atol=1e-5)
    assert np.all(batch.future[~batch.future_valid] == 0)
    assert batch.lanes[..., 4].any()


def test_gaps_and_nan_in_histories_are_masked():
    m, h = 2, 12
    boxes = np.zeros((m, 7), np.float32)
    boxes[:, 3:6] = (4.5, 1.9, 1.6)
    tracks = Tracks(
        np.arange(m, dtype=np.int64),
        boxes,
        np.zeros((m, 3), np.float32),
        np.zeros(m, np.float32),
        np.ones(m, np.int32),
        np.ones(m, np.int32),
        np.zeros(m),
    )
    x = np.tile(np.arange(h, dtype=float), (m, 1))
    y = np.zeros((m, h))
    yaw = np.zeros((m, h))
    speed = np.full((m, h), 10.0)
    valid = np.ones((m, h), bool)
    x[0, 5] = np.nan
    valid[1, :6] = False
    states, ok = history_states(tracks, np.zeros((m, h)), x, y, yaw, speed, valid)
    assert states.shape == (m, HISTORY, 6) and np.all(np.isfinite(states))
    assert not ok[0, 5 - (h - HISTORY)] and ok[0, -1]
    assert ok[1].sum() == h - 6
    feats = agent_features(states[0], ok[0], np.array([11.0, 0.0, 0.0]), 0.1)
    assert np.all(feats[~ok[0]] == 0) and np.all(np.isfinite(feats))
