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
