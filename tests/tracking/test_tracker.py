import numpy as np
import pytest

from conductor.core.clock import FakeClock
from conductor.core.contracts import Detections
from conductor.core.errors import ConfigError, TimeOrderError
from conductor.tracking.association import (
    convex_hull_area,
    gate_radii,
    giou_pairs,
    lateral_gate_radii,
    within_gate,
)
from conductor.tracking.config import TrackerConfig
from conductor.tracking.reference import ReferenceTracker, pair_giou
from conductor.tracking.tracker import BatchedTracker

DT = 0.1


def _det(boxes, scores=None):
    boxes = np.asarray(boxes, np.float32).reshape(-1, 7)
    scores = np.ones(len(boxes), np.float32) if scores is None else np.asarray(scores, np.float32)
    return Detections(boxes, scores, np.zeros(len(boxes), np.int8), 0.0)


def _car(x, y, yaw=0.0):
    return [x, y, 0.8, 4.5, 1.9, 1.6, yaw]


def _run(tracker, frames):
    return [tracker.update(_det(f), (k + 1) * DT) for k, f in enumerate(frames)]


def test_three_tracks_births_and_confirmation():
    frames = [[_car(10 * i + 1.0 * k, 0.0) for i in range(3)] for k in range(5)]
    outs = _run(BatchedTracker(TrackerConfig(min_hits=3)), frames)
    assert [len(o) for o in outs] == [0, 0, 3, 3, 3]
    assert sorted(outs[-1].ids.tolist()) == [1, 2, 3]
    np.testing.assert_allclose(outs[-1].velocities[:, 0], 10.0, atol=1.0)  # 1 m per 0.1 s


def test_crossing_tracks_keep_their_ids():
    frames = []
    for k in range(30):
        s = -15.0 + 1.0 * k  # two cars cross at the origin at k = 15
        frames.append([_car(s, 0.0, 0.0), _car(0.0, s + 0.4, np.pi / 2)])
    outs = _run(BatchedTracker(), frames)
    first = {int(i): b[:2].copy() for i, b in zip(outs[5].ids, outs[5].boxes, strict=True)}
    east = next(i for i, xy in first.items() if abs(xy[1]) < 1.0)
    for out in outs[6:]:
        row = list(out.ids).index(east)
        assert abs(out.boxes[row, 1]) < 1.0  # the eastbound id stays on the eastbound car
    assert set(outs[-1].ids.tolist()) == set(first)


def test_missed_detection_coasts_and_reassociates():
    frames = [[_car(1.0 * k, 0.0)] for k in range(12)]
    frames[6] = []
    frames[7] = []
    tracker = BatchedTracker(TrackerConfig(max_age=3, output_coasting=0))
    outs = _run(tracker, frames)
    assert len(outs[6]) == 0 and len(tracker) == 1  # coasting, not output
    assert outs[-1].ids.tolist() == outs[5].ids.tolist()
    coasting = _run(BatchedTracker(TrackerConfig(max_age=3, output_coasting=2)), frames)
    assert len(coasting[6]) == len(coasting[7]) == 1  # predicted through the gap
    assert coasting[7].last_observed[0] == pytest.approx(0.6)


def test_deaths_after_max_age():
    tracker = BatchedTracker(TrackerConfig(max_age=2))
    _run(tracker, [[_car(0, 0)]] * 3 + [[]] * 3)
    assert len(tracker) == 0 and tracker.stats.deaths == 1


def test_heading_near_pi_does_not_flip_identity():
    frames = []
    for k in range(20):
        yaw = np.pi - 0.02 if k % 2 else -np.pi + 0.02  # jitter across the ±π seam
        if k % 5 == 3:
            yaw -= np.pi  # detector front/back flip
        frames.append([_car(-1.0 * k, 0.0, yaw)])
    outs = _run(BatchedTracker(), frames)
    assert len({int(i) for o in outs for i in o.ids}) == 1
    assert abs(abs(outs[-1].boxes[0, 6]) - np.pi) < 0.1


def test_heading_born_backwards_follows_the_velocity():
    frames = [[_car(-1.0 * k, 0.0, 0.0)] for k in range(15)]  # drives west, reported east
    outs = _run(BatchedTracker(), frames)
    assert abs(abs(outs[-1].boxes[0, 6]) - np.pi) < 0.1


def test_empty_frames_and_bad_detections():
    tracker = BatchedTracker()
    assert len(tracker.update(np.zeros((0, 7)), 0.1)) == 0
    bad = np.array([_car(0, 0), [np.nan, 0, 0, 4, 2, 1, 0], _car(10, 0), [1, 1, 1, 4, 0, 1, 0]])
    tracker.update(bad, 0.2)
    assert len(tracker) == 2 and tracker.stats.rejected_detections == 2
    assert np.all(np.isfinite(tracker._s.x))
    with pytest.raises(TimeOrderError):
        tracker.update(np.zeros((0, 7)), 0.2)


@pytest.mark.parametrize(
    ("scaling", "confirm", "lateral"),
    [("time", "hits", None), ("fixed", "hits", None), ("time", "streak", None),
     ("time", "streak", 1.0)],
)  # fmt: skip
def test_batched_equals_reference(scaling, confirm, lateral):
    rng = np.random.default_rng(4)
    n_objects = 25
    start = rng.uniform(-40, 40, (n_objects, 2))
    vel = rng.uniform(-10, 10, (n_objects, 2))
    cfg = TrackerConfig(gate_scaling=scaling, confirm_on=confirm, lateral_gate_speed=lateral)
    batched, ref = BatchedTracker(cfg, FakeClock()), ReferenceTracker(cfg)
    for k in range(40):
        pos = start + vel * k * DT + rng.normal(0, 0.2, (n_objects, 2))
        yaw = np.arctan2(vel[:, 1], vel[:, 0]) + rng.normal(0, 0.05, n_objects)
        keep = rng.uniform(size=n_objects) > 0.1
        boxes = np.array([_car(x, y, h) for (x, y), h in zip(pos, yaw, strict=True)])[keep]
        fp = rng.uniform(-40, 40, (int(rng.integers(0, 3)), 2))
        boxes = np.concatenate([boxes, np.array([_car(x, y) for x, y in fp]).reshape(-1, 7)])
        scores = rng.uniform(0.2, 1.0, len(boxes))
        a = batched.update(_det(boxes, scores), (k + 1) * DT)
        b = ref.update(_det(boxes, scores), (k + 1) * DT)
        np.testing.assert_array_equal(a.ids, b.ids)
        np.testing.assert_allclose(a.boxes, b.boxes, atol=1e-6)
        np.testing.assert_allclose(a.velocities, b.velocities, atol=1e-6)
        np.testing.assert_allclose(a.position_var, b.position_var, rtol=1e-6)
        np.testing.assert_allclose(a.scores, b.scores, atol=1e-6)
    assert len(a) > 15


def test_a_tracks_confidence_is_its_detections_scores_smoothed():
    tracker = BatchedTracker(TrackerConfig(score_smoothing=0.5), FakeClock())
    car = [_car(0.0, 0.0)]
    for k, score in enumerate([0.9, 0.3, 0.3]):
        out = tracker.update(_det(car, [score]), (k + 1) * DT)
    # born at 0.9, then half of each new score: 0.6, then 0.45
    np.testing.assert_allclose(out.scores, [0.45], atol=1e-6)
    coasting = tracker.update(_det(np.zeros((0, 7))), 4 * DT)  # a miss keeps it
    np.testing.assert_allclose(coasting.scores, [0.45], atol=1e-6)
    again = tracker.update(_det(car, [1.0]), 5 * DT)
    np.testing.assert_allclose(again.scores, [0.725], atol=1e-6)
    # a score that is no probability never reaches a track
    bad = tracker.update(_det([_car(30.0, 0.0), _car(60.0, 0.0)], [-0.1, 1.5]), 6 * DT)
    assert tracker.stats.rejected_detections == 2 and len(bad) == 1
    with pytest.raises(ConfigError):
        TrackerConfig(score_smoothing=0.0)


def test_history_holds_past_states():
    tracker = BatchedTracker(TrackerConfig(history_steps=12))
    _run(tracker, [[_car(1.0 * k, 2.0)] for k in range(15)])
    h = tracker.history()
    assert h.valid.shape == (1, 12) and h.valid.all()
    assert np.all(np.diff(h.t[0]) > 0) and h.t[0, -1] - h.t[0, 0] >= 1.1 - 1e-9
    assert h.speed[0, -1] == pytest.approx(10.0, abs=1.0)


def test_giou_matches_scipy_hull():
    rng = np.random.default_rng(0)
    a = np.column_stack(
        [
            rng.uniform(-3, 3, (40, 2)),
            np.zeros(40),
            rng.uniform(2, 6, (40, 2)),
            np.ones(40),
            rng.uniform(-np.pi, np.pi, 40),
        ]
    )
    b = np.column_stack(
        [
            rng.uniform(-3, 3, (40, 2)),
            np.zeros(40),
            rng.uniform(2, 6, (40, 2)),
            np.ones(40),
            rng.uniform(-np.pi, np.pi, 40),
        ]
    )
    idx = np.arange(40)
    vec = giou_pairs(a, b, idx, idx)
    ref = [pair_giou(a[i], b[i]) for i in idx]
    np.testing.assert_allclose(vec, ref, atol=1e-9)
    square = np.array(
        [[[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [1, 0.5], [0, 0], [2, 2]]], float
    )
    assert convex_hull_area(square)[0] == pytest.approx(2.0)


def test_bad_times_raise_before_any_state_changes():
    tracker = BatchedTracker()
    frames = [[_car(1.0 * k, 0.0), _car(0.0, 1.0 * k)] for k in range(5)]
    _run(tracker, frames)
    before = (tracker._t, tracker._s.x.copy(), tracker._s.p.copy(), tracker._next_id)
    for bad in (float("nan"), float("inf"), -float("inf"), 0.1):
        with pytest.raises(TimeOrderError):
            tracker.update(np.array(frames[-1]), bad)
        assert tracker._t == before[0] and tracker._next_id == before[3]
        np.testing.assert_array_equal(tracker._s.x, before[1])
        np.testing.assert_array_equal(tracker._s.p, before[2])


def test_a_pause_longer_than_max_gap_restarts_tracking_without_overflow():
    tracker = BatchedTracker(TrackerConfig(max_gap_s=5.0))
    frames = [[_car(1.0 * k, 0.0)] for k in range(5)]
    out = _run(tracker, frames)
    assert len(out[-1]) == 1
    first_id = int(out[-1].ids[0])
    later = tracker.update(np.array([_car(4.0, 0.0)]), 1e300)  # no overflow, a fresh start
    assert np.all(np.isfinite(tracker._s.x)) and np.all(np.isfinite(tracker._s.p))
    assert len(tracker) == 1 and int(tracker._s.ids[0]) > first_id and len(later) == 0


def test_a_newborn_does_not_read_a_box_metres_away_as_its_velocity():
    # A ghost box starts a track; 0.1 s later the real car's box lies 3.8 m away. The
    # wave-1 gate (4 m at every update) lets the newborn take it: a parked car at 17 m/s.
    frames = [[_car(0.0, 0.0)], [_car(3.8, 0.0)], [_car(3.9, 0.0)], [_car(4.0, 0.0)]]
    fixed = _run(BatchedTracker(TrackerConfig(min_hits=1, gate_scaling="fixed")), frames)
    assert np.hypot(*fixed[1].velocities[0, :2]) > 10.0
    timed = _run(BatchedTracker(TrackerConfig(min_hits=1)), frames)
    assert len(timed[1]) == 2  # the ghost's track coasts; the car gets its own
    for out in timed[1:]:
        assert np.all(np.hypot(out.velocities[:, 0], out.velocities[:, 1]) < 5.0)


def test_a_fast_car_keeps_one_id_through_missed_updates_under_the_time_gate():
    frames = [[_car(14.0 * DT * k, 0.0)] for k in range(20)]  # 14 m/s
    frames[1] = []  # missed right after birth: 2.8 m from the birth box at 0.2 s
    frames[8] = frames[9] = []  # and twice once its velocity is known
    outs = _run(BatchedTracker(TrackerConfig(min_hits=3)), frames)
    assert len({int(i) for o in outs for i in o.ids}) == 1
    np.testing.assert_allclose(outs[-1].velocities[0, 0], 14.0, atol=1.0)


def test_the_time_gate_grows_with_the_time_unseen_and_is_capped():
    cfg = TrackerConfig(gate_floor=1.0, gate_speed=8.0, birth_gate_speed=20.0, gate_distance=4.0)
    hits = np.array([1, 1, 5, 5, 5])
    since = np.array([0.1, 0.5, 0.1, 0.2, 1.0])
    np.testing.assert_allclose(gate_radii(cfg, hits, since), [3.0, 4.0, 1.8, 2.6, 4.0])
    fixed = gate_radii(TrackerConfig(gate_scaling="fixed"), hits, since)
    np.testing.assert_allclose(fixed, 4.0)
    with pytest.raises(ConfigError):
        TrackerConfig(gate_scaling="mahalanobis")
    with pytest.raises(ConfigError):
        TrackerConfig(gate_speed=float("nan"))


def test_streak_confirmation_ignores_a_box_that_comes_and_goes():
    # A ghost seen every other update: 3 hits in 5 updates confirm it by total hits only.
    frames = [[_car(0.0, 0.0)] if k % 2 == 0 else [] for k in range(5)]
    by_hits = _run(BatchedTracker(TrackerConfig(output_coasting=2, confirm_on="hits")), frames)
    assert len(by_hits[4]) == 1
    by_streak = _run(BatchedTracker(TrackerConfig(output_coasting=2)), frames)
    assert all(len(o) == 0 for o in by_streak)
    steady = _run(BatchedTracker(TrackerConfig(confirm_on="streak")), [[_car(0.0, 0.0)]] * 3)
    assert len(steady[2]) == 1  # three in a row confirm it
    with pytest.raises(ConfigError):
        TrackerConfig(confirm_on="votes")


def test_the_lateral_gate_is_an_ellipse_along_the_velocity():
    cfg = TrackerConfig(gate_floor=1.5, gate_speed=8.0, lateral_gate_speed=2.0)
    hits = np.array([5, 5, 1, 5])
    since = np.full(4, 0.2)
    vel = np.array([[0.0, -3.0], [0.0, -1.0], [0.0, -3.0], [3.0, 4.0]])  # 2nd: too slow
    radii = gate_radii(cfg, hits, since)  # 3.1 m for the measured, 4 m for the newborn
    lateral = lateral_gate_radii(cfg, hits, since, vel, radii)
    np.testing.assert_allclose(lateral, [1.9, 3.1, 4.0, 1.9])
    # 3 m along the velocity is in; 3 m across it, or 2.2 m across and 1 m along, is not
    offsets = np.array([[0.0, -3.0], [3.0, 0.0], [2.2, -1.0]])[None].repeat(4, axis=0)
    inside = within_gate(offsets, radii, lateral, vel)
    np.testing.assert_array_equal(inside[0], [True, False, False])
    np.testing.assert_array_equal(inside[1], [True, True, True])  # slow: a circle
    np.testing.assert_array_equal(inside[2], [True, True, True])  # newborn: a circle
    # the 4th moves along (0.6, 0.8): 3 m across it is (2.4, -1.8), 3 m along (1.8, 2.4)
    quad = within_gate(np.array([[[2.4, -1.8], [1.8, 2.4]]]), radii[3:], lateral[3:], vel[3:])
    np.testing.assert_array_equal(quad[0], [False, True])
    assert (
        lateral_gate_radii(TrackerConfig(lateral_gate_speed=None), hits, since, vel, radii) is None
    )
    assert lateral_gate_radii(TrackerConfig(gate_scaling="fixed"), hits, since, vel, radii) is None
    with pytest.raises(ConfigError):
        TrackerConfig(lateral_gate_speed=-1.0)


def test_a_track_that_misses_an_update_does_not_jump_to_the_next_lane():
    # A slow van (3 m/s south) seen for 1 s, then missed once while a truck's box lies
    # 3 m to its side (the next lane) a little ahead: the circular 3.1 m gate lets the
    # van's track take it and read a sideways velocity; the lateral gate does not.
    south = -np.pi / 2
    van = [[[0.0, -0.3 * k, 1.1, 5.5, 2.1, 2.2, south]] for k in range(10)]
    truck = [[[3.0, -3.6 - 0.3 * k, 1.5, 8.0, 2.5, 3.0, south]] for k in range(2)]
    jump = [*van, [], *truck]
    circle = _run(BatchedTracker(TrackerConfig(lateral_gate_speed=None)), jump)
    ellipse = _run(BatchedTracker(TrackerConfig(lateral_gate_speed=2.0)), jump)
    van_id = int(circle[9].ids[0])
    assert van_id in {int(i) for i in circle[-1].ids[np.abs(circle[-1].boxes[:, 0] - 3.0) < 0.5]}
    assert np.abs(circle[-1].velocities[circle[-1].ids == van_id, 0]).max() > 2.0  # sideways
    moved = ellipse[-1].ids[np.abs(ellipse[-1].boxes[:, 0] - 3.0) < 0.5]
    assert van_id not in {int(i) for i in moved}
