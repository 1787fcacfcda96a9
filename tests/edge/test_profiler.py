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
    searched = []

    def orders_spy(conf, ok, ages, caps, reach, params):
        searched.append((len(conf), len(caps), reach))
        return profiler_orders(conf, ok, ages, caps, reach, params)

    profiler_orders = profiler.age_limited_orders
    monkeypatch.setattr(profiler, "age_limited_orders", orders_spy)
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
    # The controller's K search: 1, 4 and 16 orders, cut at 2, 8 and every CAV's picks,
    # per frame (each timed 3 times after one call that counts its picks).
    reaches = sorted({min(2, n_agents - 1), min(8, n_agents - 1), n_agents - 1})
    combos = {(n, r) for n in (1, 4, 16) for r in reaches}
    assert {(c[1], c[2]) for c in searched} == combos and {c[0] for c in searched} == {n_agents}
    assert len(searched) == 2 * 4 * len(combos)
    assert len(prof.plan.slopes) == 2 and prof.plan.samples == 2 * len(combos)
