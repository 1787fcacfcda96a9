import numpy as np
import pytest

from conductor.control.selection import Contributions
from conductor.control.track_estimate import TrackEstimate


def contributions(new_objects):
    n = len(new_objects)
    return Contributions(np.arange(n), np.linspace(10, 1, n), np.array(new_objects, np.int64))


def test_the_union_grows_with_the_new_objects_not_with_the_contributors():
    est = TrackEstimate(min_slack=2.0)
    est.observe(k_cav=0, tracks=60, raw_union_estimate=None)  # the RSU alone: 60 tracks
    c = contributions([3, 1, 0, 0])
    assert est.union_raw(0, c) == 60
    assert est.union_raw(2, c) == 64 and est.union_raw(4, c) == 64
    assert est.union(4, c) == 66  # + the minimum slack
    # The paper's form: ρ̄ = 60 tracks per contributor, so 5 contributors hold 330.
    assert est.paper(4) == pytest.approx(330.0)


def test_the_union_is_read_against_the_previous_pick():
    est = TrackEstimate()
    est.observe(k_cav=2, tracks=70, raw_union_estimate=None)
    c = contributions([3, 1, 2])
    assert est.union_raw(2, c) == 70  # the same set: the same tracks
    assert est.union_raw(0, c) == 66  # dropping both picks loses what they bring
    assert est.union_raw(3, c) == 72


def test_the_slack_learns_the_estimates_tail():
    est = TrackEstimate(min_slack=2.0)
    c = contributions([0])
    est.observe(0, 50, None)
    for m in range(10):
        raw = est.union_raw(0, c)
        est.observe(0, 50 + (5 if m % 2 else 0), raw)  # tracks jump by 5 every other update
    assert est.slack == pytest.approx(5.0, abs=0.6)
    calm = TrackEstimate(min_slack=2.0)
    calm.observe(0, 40, None)
    for _ in range(10):
        calm.observe(0, 40, calm.union_raw(0, c))
    assert calm.slack == 2.0  # an exact estimate keeps the floor
    calm.observe(0, 41, float("nan"))  # a NaN estimate is not a residual
    assert len(calm._residual) == 10


def test_the_first_update_leaves_no_residual():
    est = TrackEstimate(min_slack=2.0)
    c = contributions([0])
    est.observe(0, 80, est.union_raw(0, c))  # planned with M_prev = 0: not a residual
    assert len(est._residual) == 0 and est.slack == 2.0


def test_the_trackers_start_up_leaves_no_residual():
    # The tracker confirms nothing for its first updates, then the whole scene at once:
    # that jump is not an error of the estimate, and must not hold the slack up for a
    # whole window afterwards.
    est = TrackEstimate(min_slack=2.0)
    c = contributions([0])
    for tracks in (0, 0, 68):
        est.observe(0, tracks, est.union_raw(0, c))
    for _ in range(6):
        est.observe(0, 68, est.union_raw(0, c))
    assert est.slack == 2.0
    est.observe(0, 75, est.union_raw(0, c))  # a later jump is a residual
    assert max(est._residual) == 7
