"""What each contributor's message adds to an update's AoI: its sense-time age.

An update's AoI runs from the sense time of the *oldest* message it fuses. The anchor
(the RSU, or the stand-in at the newest CAV's sense time when its message is missing)
is always fused, so its own age is a term no choice of contributors changes. A CAV
that sensed ``a`` ms before the anchor adds ``a`` ms to the AoI if it is fused, and the
fused set adds the largest of its members' (``set_age_ms``). Unsynchronised LiDARs
(each CAV's sweep a fixed phase of up to one rotation, 100 ms, before the RSU's) and
late uplink packets make these ages real; in a synchronised world they are all 0.

The age-priced K search (``Controller.plan_orders``) compares the occlusion-aware
order of every CAV with orders restricted to the younger ones (``age_caps``): a CAV
that sees much but sensed long ago may cost more AoI than it is worth
(``docs/decisions/2026-12-21-age-priced-selection.md``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from conductor.control.selection import BlindEvidence, Contributions, rsu_blind_cells
from conductor.control.selectors import SelectorParams
from conductor.core.contracts import FeatureMessage


def message_ages_ms(messages: Sequence[FeatureMessage]) -> np.ndarray:
    """(J,) ms each CAV of ``messages[1:]`` sensed before the anchor ``messages[0]``
    (0 for one that sensed after it; messages are checked finite on construction)."""
    if len(messages) <= 1:
        return np.zeros(0)
    t_ref = float(messages[0].t_sense)
    t = np.array([float(m.t_sense) for m in messages[1:]])
    age = (t_ref - t) * 1e3
    return np.maximum(age, 0.0)


def set_age_ms(ages_ms: np.ndarray, picks: np.ndarray | Sequence[int]) -> float:
    """The age a fused set adds: its oldest member's (0 for none)."""
    picks = np.asarray(picks, np.int64)
    return float(ages_ms[picks].max()) if picks.size else 0.0


def age_caps(ages_ms: np.ndarray, ceiling_ms: float, max_caps: int) -> tuple[float, ...]:
    """The age limits whose restricted orders the K search compares, youngest first.

    The distinct ages of the eligible CAVs (``ages_ms``) at most ``ceiling_ms`` (a CAV
    older than the whole deadline can never be afforded), thinned to ``max_caps``
    evenly spaced ones that always keep the oldest affordable. With no CAV, or only
    synchronised ones, one limit: the order of every CAV, as without ages."""
    if max_caps < 1:
        raise ValueError("max_caps must be >= 1")
    ages = np.unique(np.asarray(ages_ms, float))
    if ages.size == 0:
        return (float("inf"),)
    fits = ages[ages <= ceiling_ms]
    if fits.size == 0:
        return (0.0,)  # nobody affordable: the empty order (K_cav = 0)
    if fits.size == ages.size and ages[-1] == 0.0:
        return (float("inf"),)
    if fits.size > max_caps:
        last = fits.size - 1
        keep = np.unique(last - np.round(np.linspace(0, last, max_caps)).astype(int))
        fits = fits[keep]
    return tuple(float(a) for a in fits)


def age_limited_orders(
    conf: np.ndarray,
    ok: np.ndarray,
    ages_ms: np.ndarray,
    caps: Sequence[float],
    reach: int,
    params: SelectorParams,
) -> list[tuple[float, Contributions]]:
    """The K search's candidate orders: for each age limit of ``caps``, the
    occlusion-aware greedy order of the eligible CAVs (``ok``) no older than it, at
    most ``reach`` picks long. ``conf`` (1 + J, H, W) is every agent's ψ on the RSU's
    grid, the RSU first. Each CAV's blind-cell evidence is read once for all limits
    (``BlindEvidence``); this is what ``CostProfile.plan`` times."""
    p = params
    blind = rsu_blind_cells(conf[0], p.rsu_blind_threshold, p.blind_reach_cells)
    weak = rsu_blind_cells(conf[0], p.object_rsu_threshold, p.blind_reach_cells)
    evidence = BlindEvidence.build(
        conf[1:], blind, ok, p.selection_confidence, p.cover_reach_cells, weak | blind
    )
    return [(cap, evidence.contributions(ok & (ages_ms <= cap), reach)) for cap in caps]
