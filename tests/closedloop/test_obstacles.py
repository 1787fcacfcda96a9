from dataclasses import replace

import numpy as np
import pytest

from conductor.closedloop.obstacles import from_detections, from_world_model, is_self, merge
from conductor.core.contracts import Detections, Forecast, Tracks, WorldModel


def _world_model() -> WorldModel:
    boxes = np.zeros((2, 7), np.float32)
    boxes[:, :2] = [[10.0, 0.0], [0.0, 20.0]]
    boxes[:, 3:6] = (4.5, 1.9, 1.6)
    tracks = Tracks(
        ids=np.array([4, 9], np.int64),
        boxes=boxes,
        velocities=np.array([[0.0, 0.0, 0.0], [0.0, -5.0, 0.0]], np.float32),
        position_var=np.ones(2, np.float32),
        ages=np.ones(2, np.int32),
        hits=np.ones(2, np.int32),
        last_observed=np.zeros(2),
    )
    # only track 4 has a forecast: mode 0 goes east (p 0.3), mode 1 north (p 0.7)
    steps = np.arange(1, 6, dtype=np.float32)[:, None]
    east = np.array([10.0, 0.0], np.float32) + steps * [1.0, 0.0]
    north = np.array([10.0, 0.0], np.float32) + steps * [0.0, 1.0]
    forecast = Forecast(
        track_ids=np.array([4], np.int64),
        trajectories=np.stack([east, north])[None].astype(np.float32),
        probabilities=np.array([[0.3, 0.7]], np.float32),
        source=np.zeros(1, np.int8),
        t_origin=2.0,
        dt=0.1,
    )
    return WorldModel(2.0, 2.05, tracks, forecast, 1, np.array([0, 3], np.int64))


def test_tracks_below_the_confidence_cut_are_no_obstacles():
    wm = _world_model()
    fields = {f: getattr(wm.tracks, f) for f in wm.tracks.__dataclass_fields__}
    scored = Tracks(**{**fields, "scores": np.array([0.25, 0.8], np.float32)})
    sure = WorldModel(2.0, 2.05, scored, wm.forecast, 1, wm.selected_ids)
    assert [ob.track_id for ob in from_world_model(sure, min_score=0.4)] == [9]
    assert [ob.track_id for ob in from_world_model(sure)] == [4, 9]
    # no confidence (ground truth): every track stays
    assert [ob.track_id for ob in from_world_model(wm, min_score=0.4)] == [4, 9]


def test_tracks_become_obstacles_best_mode_first_from_their_position():
    obs = {ob.track_id: ob for ob in from_world_model(_world_model())}
    four = obs[4]
    assert four.t0 == 2.0 and four.modes.shape == (2, 6, 2)
    np.testing.assert_allclose(four.modes[:, 0], [[10.0, 0.0], [10.0, 0.0]])
    np.testing.assert_allclose(four.modes[0, -1], [10.0, 5.0])  # the likelier: north
    # without a forecast: rolled forward at the track's velocity
    np.testing.assert_allclose(obs[9].positions(np.array([3.0]), 1)[0, 0], [0.0, 15.0], atol=1e-6)
    assert set(o.track_id for o in from_world_model(_world_model(), exclude={9})) == {4}
    # each carries its track's velocity (the forecast's first step is no speed)
    np.testing.assert_allclose(obs[9].velocity, [0.0, -5.0])
    np.testing.assert_allclose(four.velocity, [0.0, 0.0])


def test_the_edge_wins_within_four_metres_of_a_local_detection():
    edge = from_world_model(_world_model())
    boxes = np.zeros((2, 7), np.float32)
    boxes[:, :2] = [[12.0, 1.0], [30.0, 0.0]]  # 2.2 m from track 4; far from everything
    local = from_detections(Detections(boxes, np.ones(2, np.float32), np.zeros(2, np.int8), 2.0))
    assert [o.track_id for o in local] == [-1, -2] and not local[0].edge
    merged = merge(edge, local, t_now=2.0)
    assert sorted(o.track_id for o in merged) == [-2, 4, 9]
    # local detections are held where they were seen
    np.testing.assert_allclose(local[1].positions(np.array([5.0]), 2)[0, 0], [30.0, 0.0])


def test_a_vanished_track_is_remembered_on_its_last_forecast_for_a_while():
    """The threat's track is replaced by a new, slow one: the old forecast stays
    beside it for memory_s, then goes; a track that is still there is not doubled."""
    from conductor.closedloop.obstacles import ObstacleMemory
    from conductor.closedloop.planner import Obstacle

    def moving(tid, t0, x0, v):
        steps = np.arange(40)[:, None] * 0.1
        return Obstacle(tid, t0, 0.1, (np.array([x0, 0.0]) + steps * [v, 0.0])[None])

    memory = ObstacleMemory(memory_s=1.0)
    parked = Obstacle(3, 0.0, 1.0, np.array([[[5.0, 5.0]]]))
    first = memory.recall([moving(18, 0.0, -30.0, 12.5), parked], 0.0)
    assert [o.track_id for o in first] == [18, 3]
    later = memory.recall([moving(19, 0.5, -24.0, 5.0), parked], 0.5)
    assert sorted(o.track_id for o in later) == [3, 18, 19]
    remembered = next(o for o in later if o.track_id == 18)
    assert remembered.positions(np.array([0.5]), 1)[0, 0, 0] == pytest.approx(-30.0 + 6.25)
    assert sorted(o.track_id for o in memory.recall([parked], 1.2)) == [3, 19]  # 18 forgotten


def test_a_stale_reading_puts_every_edge_vehicle_where_it_was_at_the_represent_time():
    """Read as the present, a world model 0.5 s old shows the northbound track 9 (5 m/s)
    2.5 m short of where it is now; the re-indexed reading shows it where it is. The
    ego's own detections keep their sensing time either way."""
    from conductor.closedloop.obstacles import read_as_present
    from conductor.closedloop.planner import planner_config

    edge = from_world_model(_world_model())  # represent time 2.0
    boxes = np.zeros((1, 7), np.float32)
    boxes[0, :2] = (30.0, 0.0)
    local = from_detections(Detections(boxes, np.ones(1, np.float32), np.zeros(1, np.int8), 2.2))
    now = np.array([2.5])
    nine = next(o for o in edge if o.track_id == 9)
    np.testing.assert_allclose(nine.positions(now, 1)[0, 0], [0.0, 17.5], atol=1e-6)
    stale = {o.track_id: o for o in read_as_present([*edge, *local], 2.5)}
    assert stale[9].t0 == 2.5 and stale[-1].t0 == 2.2
    np.testing.assert_allclose(stale[9].positions(now, 1)[0, 0], [0.0, 20.0], atol=1e-6)
    np.testing.assert_allclose(stale[9].modes, nine.modes)  # the forecast itself unchanged
    assert planner_config("authors-stale").reindex_by_age is False
    assert planner_config("authors").reindex_by_age is True
    stale_default = planner_config("signal-aware-cv-stale")
    assert stale_default == replace(planner_config("signal-aware-cv"), reindex_by_age=False)


def test_a_box_overlapping_the_egos_footprint_is_the_ego_and_a_neighbour_is_not():
    pose = np.array([0.0, 0.0, np.pi / 2])  # heading north, 4.6 × 1.9
    boxes = np.array(
        [
            [0.0, -3.5, 0.8, 4.6, 1.9, 1.5, np.pi / 2],  # its own box trailing by 3.5 m
            [0.0, -1.0, 0.8, 4.6, 1.9, 1.5, 0.3],  # close to its centre, any heading
            [3.5, 0.0, 0.8, 4.6, 1.9, 1.5, np.pi / 2],  # beside it in the next lane
            [0.0, -5.0, 0.8, 4.6, 1.9, 1.5, np.pi / 2],  # the car behind, 0.4 m back
        ]
    )
    np.testing.assert_array_equal(is_self(boxes, pose, (4.6, 1.9)), [True, True, False, False])
