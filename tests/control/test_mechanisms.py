import numpy as np
import pytest

from conductor.control.prediction_cache import CachedForecast, PredictionCache
from conductor.control.risk import closest_approach, risk_scores
from conductor.control.selection import (
    BlindEvidence,
    blind_cell_contributions,
    occlusion_scores,
    rsu_blind_cells,
    select_blind_greedy,
    select_top,
)
from conductor.core.contracts import Tracks


def test_cav_that_sees_only_what_the_rsu_sees_scores_zero():
    rsu = np.zeros((10, 10))
    rsu[2:5, 2:5] = 1.0
    same = np.zeros((1, 10, 10))
    same[0, 2:5, 2:5] = 1.0
    extra = np.zeros((1, 10, 10))
    extra[0, 7:9, 7:9] = 0.9
    s = occlusion_scores(np.concatenate([same, extra]), rsu)
    assert s[0] == pytest.approx(0.0) and s[1] == pytest.approx(4 * 0.9)
    assert select_top(s, np.array([True, True]), 1).tolist() == [1]
    assert select_top(s, np.array([True, False]), 2).tolist() == [0]  # distance gate


def test_background_confidence_does_not_outweigh_objects():
    rsu = np.full((100, 100), 0.01)
    rsu[10:13, 10:13] = 0.95
    wide = np.full((1, 100, 100), 0.01)  # overlaps the whole grid, sees nothing new
    wide[0, 10:13, 10:13] = 0.95
    narrow = np.zeros((1, 100, 100))  # covers a corner only, with one hidden object
    narrow[0, 80:83, 80:83] = 0.9
    both = np.concatenate([wide, narrow])
    assert np.argmax(occlusion_scores(both, rsu)) == 1
    assert np.argmax(occlusion_scores(both, rsu, confident=0.0)) == 0  # raw eq. 2


def test_rsu_blind_cells_exclude_the_rsus_evidence_and_its_neighbours():
    rsu = np.zeros((8, 8))
    rsu[3, 3] = 0.2  # weak, but the RSU sees something there
    blind = rsu_blind_cells(rsu, threshold=0.1, reach=1)
    assert not blind[2:5, 2:5].any() and blind[0, 0] and blind[5, 5]
    assert rsu_blind_cells(rsu, reach=0).sum() == 63


def test_blind_greedy_prefers_complementary_cavs_over_duplicates():
    blind = np.ones((12, 12), bool)
    blind[:, :2] = False  # the RSU sees the two left columns
    conf = np.zeros((4, 12, 12))
    conf[0, 2:6, 2:6] = 0.95  # sees a hidden row: 16 cells
    conf[1, 2:6, 2:6] = 0.8  # the same row again, less sure
    conf[1, 2:3, 6:8] = 0.8  # ... and two cells more
    conf[2, 8:11, 8:11] = 0.4  # another hidden row: 9 cells
    conf[3, :, :2] = 0.95  # only what the RSU already sees
    ok = np.ones(4, bool)
    assert select_blind_greedy(conf, blind, ok, 2).tolist() == [0, 2]
    # Top-K by eq. 2's independent scores takes the duplicate instead.
    top2 = select_top(occlusion_scores(conf, np.where(blind, 0.0, 1.0), 0.3), ok, 2)
    assert sorted(top2.tolist()) == [0, 1]
    # Below the confidence floor evidence does not count; the distance gate holds.
    assert select_blind_greedy(conf, blind, ok, 1, confident=0.5).tolist() == [0]
    gated = np.array([False, True, True, True])
    assert select_blind_greedy(conf, blind, gated, 4).tolist() == [1, 2, 3]


def test_blind_greedy_counts_a_one_cell_offset_view_as_covered():
    blind = np.ones((12, 12), bool)
    conf = np.zeros((3, 12, 12))
    conf[0, 2:6, 2:6] = 0.9  # a hidden row
    conf[1, 3:7, 3:7] = 0.9  # the same row, warped one cell off: 7 cells outside the first
    conf[2, 9:11, 9:11] = 0.5  # a different object: 4 cells
    ok = np.ones(3, bool)
    assert select_blind_greedy(conf, blind, ok, 2).tolist() == [0, 2]
    # Without the reach, the offset fringe (7 × 0.9) outweighs the new object (4 × 0.5).
    assert select_blind_greedy(conf, blind, ok, 2, cover_reach=0).tolist() == [0, 1]


def test_contributions_follow_the_greedy_order_and_count_new_objects():
    blind = np.ones((16, 16), bool)
    blind[:, :2] = False  # the RSU sees the two left columns
    conf = np.zeros((5, 16, 16))
    conf[0, 2:4, 3:5] = 0.9  # two hidden objects, apart
    conf[0, 8:10, 3:5] = 0.9
    conf[1, 2:4, 3:5] = 0.9  # the first of them again: nothing new
    conf[2, 12:14, 12:14] = 0.8  # a third object
    conf[3, :, :2] = 0.95  # what the RSU sees already
    conf[4, 12:14, 8:10] = 0.9  # a fourth object, but beyond the distance gate
    ok = np.array([True, True, True, True, False])
    c = blind_cell_contributions(conf, blind, ok)
    assert c.order.tolist() == [0, 2, 1, 3]  # CAV 4 is not a candidate
    for k in range(1, 5):  # the first k are exactly the selector's pick of k
        assert c.order[:k].tolist() == select_blind_greedy(conf, blind, ok, k).tolist()
    assert c.new_objects.tolist() == [2, 1, 0, 0]
    assert c.objects_added(1) == 2 and c.objects_added(4) == 3 and c.objects_added(0) == 0
    assert np.all(np.diff(c.evidence) <= 0)  # diminishing along the order
    assert c.evidence[2:].tolist() == [0.0, 0.0]
    # Pick 2 (CAV 1) sees the first object a second time; the others see nothing twice.
    assert c.repeats.sum(axis=1).tolist() == [0, 0, 1, 0]
    assert c.repeats[2, 1] == 1
    assert c.views_added(4, 0.0) == 0.0
    assert c.views_added(2, 0.5) == 0.0 and c.views_added(3, 0.5) == 0.5
    # A limit stops the greedy early with the same head; none of it reads the ineligible.
    head = blind_cell_contributions(conf, blind, ok, limit=2)
    assert head.order.tolist() == [0, 2] and head.new_objects.tolist() == [2, 1]
    np.testing.assert_array_equal(head.repeats, c.repeats[:2])
    assert blind_cell_contributions(conf, blind, ok, limit=0).order.size == 0
    assert blind_cell_contributions(conf, blind, np.zeros(5, bool)).order.size == 0
    # one read of the evidence serves the orders of its subsets (the age-limited ones)
    read = BlindEvidence.build(conf, blind, ok)
    sub = np.array([True, False, True, False, False])
    assert read.contributions(sub).order.tolist() == [0, 2]
    with pytest.raises(ValueError, match="not eligible"):
        read.contributions(np.ones(5, bool))  # CAV 4 was never read
    conf[4] = np.nan  # whatever an ineligible CAV's map holds changes nothing
    np.testing.assert_array_equal(blind_cell_contributions(conf, blind, ok).evidence, c.evidence)


def test_repeated_views_of_one_object_are_worth_less_each_time():
    blind = np.ones((12, 12), bool)
    conf = np.zeros((4, 12, 12))
    conf[:, 4:6, 4:6] = 0.9  # four CAVs see the same hidden object
    conf[0, 9:11, 9:11] = 0.9  # the first also sees a second one
    c = blind_cell_contributions(conf, blind, np.ones(4, bool))
    assert c.new_objects.tolist() == [2, 0, 0, 0]
    # the second, third and fourth views of the shared object: 1, 2 and 3 views before
    assert [int(np.argmax(r)) for r in c.repeats[1:]] == [1, 2, 3]
    assert c.views_added(4, 0.5) == pytest.approx(0.5 + 0.25 + 0.125)


def _tracks(xy, yaw, v):
    n = len(xy)
    boxes = np.zeros((n, 7), np.float32)
    boxes[:, :2] = xy
    boxes[:, 3:6] = (4.5, 1.9, 1.6)
    boxes[:, 6] = yaw
    vel = np.zeros((n, 3), np.float32)
    vel[:, :2] = v
    return Tracks(
        np.arange(1, n + 1, dtype=np.int64),
        boxes,
        vel,
        np.zeros(n, np.float32),
        np.ones(n, np.int32),
        np.ones(n, np.int32),
        np.zeros(n),
    )


def _straight(x0, y0, heading, speed):
    k = np.arange(1, 51) * 0.1
    pts = np.stack([x0 + np.cos(heading) * speed * k, y0 + np.sin(heading) * speed * k], -1)
    return CachedForecast(pts[None].astype(np.float32), np.ones(1), t_origin=0.0, dt=0.1, source=0)


def test_divergence_with_heading_wrap_at_180_degrees():
    cache = PredictionCache()
    cache.store(1, _straight(0.0, 0.0, np.pi, 10.0))  # westbound, heading +180°
    # At t = 0.5 the forecast says (-5, 0). The track is there with heading -179.5°.
    ok = _tracks([[-5.0, 0.0]], [-np.pi + np.deg2rad(0.5)], [[-10.0, 0.0]])
    assert not cache.divergent(ok, 0.5)[0]
    off = _tracks([[-5.0, 1.5]], [np.pi], [[-10.0, 0.0]])  # 1.5 m > max(0.5, 1.0)
    assert cache.divergent(off, 0.5)[0]
    turned = _tracks([[-5.0, 0.0]], [np.pi - np.deg2rad(15)], [[-10.0, 0.0]])
    assert cache.divergent(turned, 0.5)[0]
    new = _tracks([[0.0, 0.0], [1.0, 1.0]], [0.0, 0.0], [[0, 0], [0, 0]])
    assert cache.divergent(new, 0.5)[1]  # track 2 has no cache


def test_cache_ages_and_evicts():
    cache = PredictionCache()
    cache.store(1, _straight(0, 0, 0, 0))
    cache.store(2, _straight(0, 0, 0, 0))
    for _ in range(10):
        cache.age_and_evict(np.array([1]))
    assert list(cache.entries) == [1]
    stopped = _tracks([[0.0, 0.0]], [0.0], [[0.0, 0.0]])
    assert cache.divergent(stopped, 0.3)[0]  # max cache age forces a refresh


def test_risk_ordering():
    cav_p = np.array([[0.0, 0.0]])
    cav_v = np.array([[10.0, 0.0]])
    pos = np.array([[30.0, -30.0], [30.0, -30.0], [30.0, 30.0], [200.0, 0.0]])
    vel = np.array([[0.0, 10.0], [0.0, 10.0], [0.0, 10.0], [-1.0, 0.0]])
    r = risk_scores(pos, vel, cav_p, cav_v, np.full(4, -1), np.array([True, False, False, False]))
    # 0 and 1 cross the CAV's path at (30, 0) together with it; 0 is in an RSU blind cell.
    assert r[0] == pytest.approx(2 * r[1]) and r[1] > 0
    assert r[2] == 0.0  # moving away: closest approach at t=0 is 42 m
    assert r[3] == 0.0  # far and slow
    ca = closest_approach(pos[:1], vel[:1], cav_p, cav_v, 5.0)
    assert ca[0, 0] == pytest.approx(0.0, abs=1e-9)


def test_a_reused_forecast_is_reanchored_at_the_current_time():
    from conductor.control.prediction_cache import CachedForecast

    steps = np.arange(1, 6, dtype=np.float32)  # x = 1..5 m at t0 + 0.1 .. t0 + 0.5 s
    modes = np.stack([np.stack([steps, 0 * steps], -1), np.stack([0 * steps, steps], -1)])
    entry = CachedForecast(modes, np.array([0.7, 0.3], np.float32), t_origin=2.0, dt=0.1, source=1)
    now = entry.retimed(2.2)  # two steps later: waypoint 0 is now x = 3
    np.testing.assert_allclose(now[0, :, 0], [3, 4, 5, 6, 7])
    np.testing.assert_allclose(now[1, :, 1], [3, 4, 5, 6, 7])
    np.testing.assert_allclose(entry.retimed(2.0), modes)
    np.testing.assert_allclose(entry.retimed(3.0)[0, :, 0], [11, 12, 13, 14, 15])


def test_shadow_selector_prefers_the_cav_that_sees_behind_the_blocker():
    from conductor.control.selection import select_shadow_greedy, shadow_cells, shadow_visibility

    cells = shadow_cells(20.0)
    blocker = np.array([[10.0, 0.0]])  # a vehicle 10 m east of the RSU
    rsu = shadow_visibility(np.zeros(2), blocker, cells)
    behind = np.array([[16.0, 0.0]])  # on the same ray, beyond the blocker
    assert not rsu[np.argmin(np.hypot(*(cells - behind).T))]
    assert rsu[np.argmin(np.hypot(*(cells - np.array([[-16.0, 0.0]])).T))]
    cavs = np.array([[-15.0, 5.0], [15.0, 8.0], [14.0, -8.0]])  # west, and two east
    ok = np.array([True, True, True])
    first = select_shadow_greedy(cavs, blocker, ok, 1, 20.0)
    assert first.tolist() in ([1], [2])  # an eastern CAV sees into the shadow
    two = select_shadow_greedy(cavs, blocker, ok, 2, 20.0)
    assert len(set(two.tolist())) == 2
    gated = select_shadow_greedy(cavs, blocker, np.array([True, False, False]), 2, 20.0)
    assert gated.tolist() == [0]  # only eligible CAVs, at most as many as there are


def test_contributions_also_count_objects_the_rsu_sees_only_faintly():
    rsu = np.zeros((12, 12))
    rsu[2:4, 2:4] = 0.2  # the RSU has a faint view of an object: not blind, yet missed
    blind = rsu_blind_cells(rsu, threshold=0.1, reach=1)
    weak = rsu_blind_cells(rsu, threshold=0.3, reach=1)
    conf = np.zeros((2, 12, 12))
    conf[0, 2:4, 2:4] = 0.9  # makes the faint object confident
    conf[1, 8:10, 8:10] = 0.9  # a fully hidden one
    ok = np.ones(2, bool)
    strict = blind_cell_contributions(conf, blind, ok)
    loose = blind_cell_contributions(conf, blind, ok, weak=weak | blind)
    assert strict.order.tolist() == loose.order.tolist() == [1, 0]  # the selector's order
    assert strict.new_objects.tolist() == [1, 0] and loose.new_objects.tolist() == [1, 1]
