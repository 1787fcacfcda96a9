"""A contributor's sequence survives restarts; its selective uplink fails open."""

import time

import numpy as np

from conductor.core.contracts import Forecast, Tracks, WorldModel
from conductor.edge import wire
from conductor.service.contributor import Selection, Sequencer


def _world(asked):
    tracks = Tracks(
        np.zeros(0, np.int64), np.zeros((0, 7), np.float32), np.zeros((0, 3), np.float32),
        np.zeros(0, np.float32), np.zeros(0, np.int32), np.zeros(0, np.int32),
        np.zeros(0, np.float64), np.zeros(0, np.int8),
    )  # fmt: skip
    fc = Forecast(
        np.zeros(0, np.int64), np.zeros((0, 6, 50, 2), np.float32), np.zeros((0, 6), np.float32),
        np.zeros(0, np.int8), 10.0, 0.1,
    )  # fmt: skip
    w = WorldModel(10.0, 10.1, tracks, fc, 0, np.array([0]), np.array(asked, np.int64))
    return wire.serialize(w, 1)


def test_sequence_numbers_keep_rising_across_a_restart():
    a = Sequencer()
    first = [a.next() for _ in range(100)]
    assert all(y > x for x, y in zip(first, first[1:], strict=False))
    time.sleep(0.01)  # a restart takes longer than the 100 µs a burst ran ahead
    restarted = Sequencer()  # a new process: no stored state
    assert restarted.next() > first[-1]


def test_selection_follows_the_newest_world_model_and_fails_open():
    sel = Selection(1001, timeout_s=0.5)
    assert sel.wants_features(100.0)  # nothing heard yet: send features
    sel.observe(_world([1000]), 100.0)
    assert not sel.wants_features(100.1)
    sel.observe(_world([1001, 1000]), 100.2)
    assert sel.wants_features(100.3)
    sel.observe(_world([]), 100.4)
    assert not sel.wants_features(100.5)
    assert sel.wants_features(101.0)  # the edge went quiet: fail open
    sel.observe(b"garbage", 101.1)
    assert sel.unreadable == 1 and sel.heard == 3


def test_a_feature_hold_keeps_sending_after_the_selection_moves_on():
    held = Selection(1001, timeout_s=0.5, hold_s=0.25)
    plain = Selection(1001, timeout_s=0.5)
    for sel in (held, plain):
        sel.observe(_world([1001]), 100.0)
        sel.observe(_world([1000]), 100.1)
    assert held.wants_features(100.2) and not plain.wants_features(100.2)
    held.observe(_world([1000]), 100.2)
    assert held.wants_features(100.24)
    assert not held.wants_features(100.3)  # 0.3 s since it was last asked


def test_the_pose_forgery_fault_shifts_only_the_claimed_pose():
    from conductor.core.contracts import AgentKind, FeatureMessage
    from conductor.service.contributor import Contributor, ContributorConfig
    from conductor.service.envelope import Gate, GateConfig

    class Source:
        agent_id = 1001

    pose = np.eye(4)
    pose[:2, 3] = (10.0, -3.0)
    base = FeatureMessage(1001, AgentKind.CAV, 50.0, pose, b"features")
    gate = Gate(None, GateConfig(require_signature=False))
    honest = Contributor(Source(), None, ContributorConfig())._frames(base, True)
    forger = Contributor(Source(), None, ContributorConfig(pose_offset_m=7.5))._frames(base, True)
    got = [gate.check(f, 50.0).message for f in (*honest, *forger)]
    assert got[0].pose[0, 3] == 10.0 and got[1].pose[0, 3] == 17.5
    assert got[1].pose[1, 3] == -3.0 and got[1].payload == got[0].payload == b"features"
    assert base.pose[0, 3] == 10.0  # the source's own message is not changed
