import pytest

from conductor.core.errors import ConfigError
from conductor.perception.dataset import FIRST_HELD_OUT_SWEEP, training_runs


def test_the_training_split_takes_as_many_sweep_geometries_as_asked():
    def sweeps(runs):
        return [r.name for r in runs if "sweep" in r.name]

    assert len(sweeps(training_runs(sweep_locales=32))) == 32
    assert sweeps(training_runs(world="realistic", sweep_locales=2)) == [
        "realistic-sweep-000",
        "realistic-sweep-001",
    ]
    with pytest.raises(ConfigError, match="sweep_locales"):
        training_runs(sweep_locales=FIRST_HELD_OUT_SWEEP + 1)  # would train on held-out geometries
