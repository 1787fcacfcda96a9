import numpy as np
import pytest

from conductor.core.errors import ConfigError
from conductor.sim.presets import LOCALE_A, LOCALE_B, preset, sweep_locale


def test_named_presets():
    assert preset("locale-a") is LOCALE_A
    assert preset("locale-b") is LOCALE_B
    assert LOCALE_A.geometry.junction == "4way" and LOCALE_B.geometry.junction == "T"
    with pytest.raises(ConfigError, match="unknown preset 'nope'"):
        preset("nope")
    with pytest.raises(ConfigError, match="family"):
        preset("sweep")


def test_sweep_is_deterministic_and_varied():
    a = [sweep_locale(i, 0) for i in range(12)]
    b = [sweep_locale(i, 0) for i in range(12)]
    assert a == b
    assert sweep_locale(0, 1) != a[0]
    assert len({c.geometry.junction for c in a}) == 2
    shares = np.array([c.traffic.cav_share for c in a])
    assert shares.min() >= 0.05 and shares.max() <= 0.95
    with pytest.raises(ConfigError):
        sweep_locale(-1)


def test_the_realistic_world_changes_only_the_study_presets_content():
    from conductor.sim.presets import in_world, realistic_world, sweep_locale, world_of

    for name in ("locale-a", "locale-b"):
        ideal = preset(name)
        real = realistic_world(ideal)
        assert world_of(ideal) == "ideal" and world_of(real) == "realistic"
        assert real.name == ideal.name and real.geometry.junction == ideal.geometry.junction
        assert realistic_world(real) == real  # applying it twice changes nothing more
    a, b = realistic_world(preset("locale-a")), realistic_world(preset("locale-b"))
    assert all(v.name != "truck" for v in a.traffic.fleet)  # a residential 4-way
    assert b.geometry.parking_occupancy > preset("locale-b").geometry.parking_occupancy
    sweep = sweep_locale(3)
    assert in_world(sweep, "realistic").geometry == sweep.geometry
    assert in_world(sweep, "realistic").traffic == sweep.traffic
