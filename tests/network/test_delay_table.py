import numpy as np
import pytest

from conductor.core.errors import ConfigError
from conductor.network.delay_table import (
    format_table,
    load_table,
    lognormal_params,
    packaged_table,
    parse_table,
)


def test_default_uplink_reproduces_the_paper_anchors():
    table = packaged_table("uplink_default")
    assert table.lookup(4, 17000).mean_ms == pytest.approx(17.0, rel=0.05)
    assert table.lookup(31, 17000).mean_ms == pytest.approx(36.0, rel=0.05)
    for n in (4, 8, 16, 24, 31):
        assert table.lookup(n, 17000).prr >= 0.97
    means = [table.lookup(n, 16896).mean_ms for n in range(4, 33)]
    assert np.all(np.diff(means) > 0)  # grows with the number of uplinks
    assert table.lookup(16, 1000).mean_ms < table.lookup(16, 16896).mean_ms
    assert "provenance" in table.provenance


def test_sampled_mean_and_p95_match_the_table():
    table = packaged_table("uplink_default")
    rng = np.random.default_rng(0)
    draws = table.sample(24, 16896, rng, size=200_000)
    point = table.lookup(24, 16896)
    assert draws.mean() == pytest.approx(point.mean_ms, rel=0.01)
    assert np.percentile(draws, 95) == pytest.approx(point.p95_ms, rel=0.01)
    again = table.sample(24, 16896, np.random.default_rng(0), size=200_000)
    np.testing.assert_array_equal(draws, again)  # deterministic per seed


def test_unicast_counterfactual_anchors():
    table = packaged_table("downlink_unicast")
    assert table.lookup(24, 13000).p95_ms == pytest.approx(301.0)
    assert table.lookup(24, 13000).prr == pytest.approx(0.372)
    assert table.lookup(31, 13000).p95_ms == pytest.approx(952.0)
    assert table.lookup(31, 13000).prr == pytest.approx(0.222)


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("a,b\n1,2\n", "header"),
        ("n,payload_bytes,mean_ms,p95_ms,prr\n4,1000,10,9,0.9\n", "mean < p95"),
        ("n,payload_bytes,mean_ms,p95_ms,prr\n4,1000,10,12,1.5\n", "prr"),
        ("n,payload_bytes,mean_ms,p95_ms,prr\n4,1000,x,12,0.9\n", "not numeric"),
        ("n,payload_bytes,mean_ms,p95_ms,prr\n4,1000,10,12\n", "fields"),
        ("n,payload_bytes,mean_ms,p95_ms,prr\n4,1000,10,12,0.9\n8,2000,10,12,0.9\n", "grid"),
        ("n,payload_bytes,mean_ms,p95_ms,prr\n", "no rows"),
        ("n,payload_bytes,mean_ms,p95_ms,prr\n4,1000,10,100,0.9\n", "lognormal"),
    ],
)
def test_malformed_tables(text, fragment):
    with pytest.raises(ConfigError, match=fragment):
        parse_table(text)


def test_invalid_lookups():
    table = packaged_table("uplink_default")
    with pytest.raises(ConfigError, match=">= 1"):
        table.lookup(0, 1000)
    with pytest.raises(ConfigError, match="payload"):
        table.lookup(4, -1)


def test_round_trip_through_a_file(tmp_path):
    table = packaged_table("uplink_default")
    path = tmp_path / "t.csv"
    path.write_text(format_table(table))
    again = load_table(path)
    np.testing.assert_allclose(again.mean, table.mean, atol=0.01)
    with pytest.raises(ConfigError, match="cannot read"):
        load_table(tmp_path / "missing.csv")


def test_lognormal_params_hit_mean_and_p95():
    mu, s = lognormal_params(30.0, 40.0)
    assert np.exp(mu + s**2 / 2) == pytest.approx(30.0)
    assert np.exp(mu + 1.6448536269514722 * s) == pytest.approx(40.0)
