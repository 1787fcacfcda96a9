"""Named network conditions: the AoI model with its tails scaled (issue #20's stress test).

* ``default``: the shipped uplink table and the NR-MBS downlink (9 ms mean, 10.5 p95).
* ``stressed``: every uplink p95 ×3, up to 3.8× its mean (means unchanged, so the
  tail alone grows; a lognormal's p95 cannot pass 3.87× its mean) and a
  congested multicast downlink (40 ms mean, 46 ms p95, 5 % of publishes lost).
* ``calm``: every uplink p95 halfway down to its mean and the default downlink.

A condition changes only the radio; the stage times and everything else stay.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from conductor.core.errors import ConfigError
from conductor.network.aoi import AoIModel
from conductor.network.delay_table import DelayTable, packaged_table
from conductor.network.links import MulticastDownlink, Uplink

MAX_TAIL = 3.8  # p95 / mean: a lognormal's p95 stays below 3.87x its mean


def scaled_tail(table: DelayTable, factor: float) -> DelayTable:
    """``table`` with a longer or shorter tail: factor ≥ 1 multiplies every p95 by
    ``factor``, up to 3.8× its mean (the longest tail a lognormal with that mean has);
    factor < 1 moves it to mean + factor × (p95 − mean). The means stay, and a p95 is
    kept just above its mean."""
    if factor >= 1.0:
        p95 = np.maximum(table.p95, np.minimum(table.p95 * factor, table.mean * MAX_TAIL))
    else:
        p95 = table.mean + factor * (table.p95 - table.mean)
    return replace(table, p95=np.maximum(p95, table.mean * 1.001))


def network_model(name: str) -> AoIModel:
    """The AoI model of a named condition."""
    base = packaged_table("uplink_default")
    if name == "default":
        return AoIModel()
    if name == "stressed":
        return AoIModel(
            uplink=Uplink(scaled_tail(base, 3.0)),
            downlink=MulticastDownlink(40.0, 46.0, prr=0.95),
        )
    if name == "calm":
        return AoIModel(uplink=Uplink(scaled_tail(base, 0.5)))
    raise ConfigError(f"unknown network condition {name!r}: one of {list(CONDITIONS)}")


CONDITIONS = ("default", "stressed", "calm")
