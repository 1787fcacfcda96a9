import numpy as np
import pytest

from conductor.core.errors import ConfigError
from conductor.network.conditions import network_model, scaled_tail
from conductor.network.delay_table import packaged_table


def test_the_stressed_uplink_has_a_longer_tail_and_the_same_mean():
    base = packaged_table("uplink_default")
    long = scaled_tail(base, 3.0)
    short = scaled_tail(base, 0.5)
    np.testing.assert_array_equal(long.mean, base.mean)
    assert np.all(long.p95 >= base.p95) and np.all(long.p95 <= 3.8 * base.mean + 1e-9)
    assert np.all(short.p95 < base.p95) and np.all(short.p95 > base.mean)
    rng = np.random.default_rng(0)
    draws = {
        name: [network_model(name).uplink.send(10, 20_000, rng) for _ in range(4000)]
        for name in ("calm", "default", "stressed")
    }
    p95 = {k: np.nanpercentile(v, 95) for k, v in draws.items()}
    assert p95["calm"] < p95["default"] < p95["stressed"]
    with pytest.raises(ConfigError, match="unknown network condition"):
        network_model("lunar")
