"""The optional ns-3 re-calibration (needs `pip install '.[ns3]'`; marked slow)."""

import numpy as np
import pytest

pytestmark = pytest.mark.slow


def test_ns3_regenerates_an_uplink_table(tmp_path):
    pytest.importorskip("ns")
    from conductor.network.delay_table import format_table, load_table
    from conductor.network.ns3_calibration import calibrate

    table = calibrate((4, 8), 16896, bandwidth_rb=50, seconds=0.6)
    assert table.mean.shape == (2, 1)
    assert np.all(table.mean > 1.0) and np.all(table.prr > 0.5)
    path = tmp_path / "ns3.csv"
    path.write_text(format_table(table))
    assert load_table(path).lookup(6, 16896).mean_ms > 0
