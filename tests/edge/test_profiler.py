"""The profiler times the edge's own stages, its selector included, and fits eq. 1."""

import numpy as np

from conductor.control.selectors import BlindCellSelector
from conductor.edge import profiler


def test_profile_times_the_edges_selector_with_its_m_prev_driver(scene, monkeypatch):
    frames, _, model, predictor = scene
    calls = []

    class Spy(BlindCellSelector):
        def __call__(self, ctx, k):
            calls.append((len(ctx.conf), len(ctx.blockers), k))
            return super().__call__(ctx, k)

    monkeypatch.setattr(profiler, "make_selector", lambda name: Spy())
    prof = profiler.profile_stages(
        model,
        predictor,
        frames[:2],
        k_values=(0, 2, 4),
        m_values=(5, 10),
        fresh_values=(1, 3),
    )
    n_agents = len(frames[0].agents)
    assert {c[1] for c in calls} == {0, 30, 90}  # M_prev swept as blockers
    assert {c[2] for c in calls} == {4} and max(c[0] for c in calls) == n_agents
    assert len(prof.filter.slopes) == 2 and prof.filter.samples == len(calls) // 3
    assert prof.fuse.samples == 2 * 3 and prof.track.samples == 2 and prof.predict.samples == 2
    # The overhead is measured (serialize + bookkeeping of whole steps), one per frame.
    assert prof.overhead.samples == 2 and np.isfinite(prof.overhead.intercept)
    assert prof.overhead.intercept > 0.0
    assert "occlusion" in prof.notes
