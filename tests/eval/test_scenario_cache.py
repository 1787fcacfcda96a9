"""The encoded-scenario cache: an exact round trip, and nothing stale or executable loads."""

import pickle

import numpy as np

from conductor.eval.experiments import scenario_cache
from conductor.perception.encoded import EncodedFrame, without_clouds


def _encoded(scene):
    frames, messages, _, _ = scene
    return [
        EncodedFrame(without_clouds(f), tuple(m)) for f, m in zip(frames, messages, strict=True)
    ]


def test_round_trip_is_exact(scene, tmp_path):
    frames = _encoded(scene)
    path = tmp_path / "s.npz"
    scenario_cache.save(path, "k1", frames)
    back = scenario_cache.load(path, "k1")
    assert back is not None and len(back) == len(frames)
    for a, b in zip(frames, back, strict=True):
        assert (a.frame.index, a.frame.t, a.frame.signal_phase) == (
            b.frame.index,
            b.frame.t,
            b.frame.signal_phase,
        )
        for name in a.frame.gt.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(a.frame.gt, name), getattr(b.frame.gt, name))
        assert [s.agent.agent_id for s in a.frame.agents] == [
            s.agent.agent_id for s in b.frame.agents
        ]
        for ma, mb in zip(a.messages, b.messages, strict=True):
            assert (ma.agent_id, ma.kind, ma.t_sense, ma.payload) == (
                mb.agent_id,
                mb.kind,
                mb.t_sense,
                mb.payload,
            )
            np.testing.assert_array_equal(ma.pose, mb.pose)


def test_another_key_a_damaged_file_or_a_pickle_is_a_miss(scene, tmp_path):
    path = tmp_path / "s.npz"
    scenario_cache.save(path, "old-code", _encoded(scene))
    assert scenario_cache.load(path, "new-code") is None  # changed code or weights
    assert scenario_cache.load(tmp_path / "absent.npz", "k") is None
    path.write_bytes(path.read_bytes()[:200])  # truncated
    assert scenario_cache.load(path, "old-code") is None

    class Boom:
        def __reduce__(self):
            return (exec, ("raise SystemExit('code ran')",))

    with open(path, "wb") as fh:  # what the old pickle cache would have executed
        pickle.dump(Boom(), fh)
    assert scenario_cache.load(path, "old-code") is None


def test_the_key_follows_the_source_and_the_scenario():
    a = scenario_cache.entry_key("locale-a|100|20", "ideal")
    assert a == scenario_cache.entry_key("locale-a|100|20", "ideal")
    assert a != scenario_cache.entry_key("locale-a|101|20", "ideal")
    assert len(scenario_cache.source_hash()) == 12


def test_a_scenario_simulates_its_world_and_keys_its_cache_by_the_worlds_weights():
    from conductor.eval.experiments.cells import Scenario
    from conductor.sim.presets import world_of

    ideal = Scenario("locale-b", 200, 3, world="ideal")
    real = Scenario("locale-b", 200, 3, world="realistic")
    assert world_of(ideal.sim_config()) == "ideal"
    assert world_of(real.sim_config()) == "realistic"
    assert ideal.key != real.key
    sweep = Scenario("sweep-2", 100, 3, world="realistic")
    assert world_of(sweep.sim_config()) == "realistic"
