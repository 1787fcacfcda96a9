"""Closed-loop scenarios (NHTSA pre-crash typology) on junctions the simulator builds.

**LTAP/OD** (paper Fig. 6): a 4-way junction, the RSU on the NE pole (the locale
frame's origin). The ego comes from the south and turns left (west) on a protected
left arrow; a non-connected vehicle eastbound at 13 m/s runs its red light through
the ego's path. Seeds vary when the threat would reach the conflict point, within
``threat_window_s`` of the ego's own arrival there (so without braking they meet),
and the queued CAVs' positions in their lanes. *Visibility* ``occluded``: three
vans parked at the west arm's south curb (the ego's diagonal sight line) and a van, a
truck and a van stopped at the red in the lane beside the threat's (the RSU's sight
line down the west arm) (``tests/closedloop`` checks that they block the ego's and the RSU's
view of the threat); ``clear``: none. *Load*: ``load`` CAVs queued at the red lights
of the east and north approaches, uplinking to the edge.

Times: the run's t = 0 is the start of the left arrow; everything is placed at
t = 0 (no warm-up, no random arrivals), so a scenario is exactly reproducible from
its seed.

**SCP** (straight crossing paths): the same junction, threat and occluders; the ego
goes straight through from the south on the N/S green, CAVs queue at the east
approach's red and in the north approach's left-turn lane.

**Blind overtake**: on the north approach a slow truck (and a van beside it, at its
speed) hold the ego's lanes; the ego follows the truck and overtakes it through the
oncoming lane once that lane is clear (``closedloop.overtake``), where a
non-connected car comes north across the junction, hidden from the ego by the truck.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from conductor.closedloop.methods import CLOSED_LOOP_WORLD
from conductor.core.errors import ConfigError
from conductor.sim.config import GeometryConfig, SimConfig, TrafficConfig
from conductor.sim.locale_map import LocaleMap, Turn

Visibility = Literal["occluded", "clear"]

# compass index of an arm before rotation (LocaleMap.arm_ids)
EAST, NORTH, WEST, SOUTH = 0, 1, 2, 3
CAR = (4.6, 1.9, 1.55)
VAN = (5.3, 2.05, 2.2)
TRUCK = (8.5, 2.5, 3.6)
BUS = (12.0, 2.55, 3.2)


@dataclass(frozen=True)
class Placement:
    """A vehicle put on a movement: from (compass) arm, turn, lane index (0 inner)."""

    arm: int
    turn: Turn
    lane: int
    s_to_stop: float  # metres before the stop line (negative: past it)
    speed: float
    size: tuple[float, float, float] = CAR
    is_cav: bool = False


@dataclass(frozen=True)
class Scenario:
    name: str
    visibility: Visibility
    load: int
    seed: int
    sim: SimConfig
    ego: Placement
    threat: Placement
    threat_offset_s: float  # threat's arrival at the conflict minus the ego's
    queued: tuple[Placement, ...]
    occluders: tuple[Placement, ...]  # vehicles that keep their speed (scripted)
    duration_s: float
    # the vehicle the ego follows in its lane and overtakes through the oncoming lane
    # (scripted at its speed; ``closedloop.overtake``); None: no overtake
    lead: Placement | None = None


def movement_of(locale: LocaleMap, arm: int, turn: Turn, lane: int) -> int:
    """The id of the movement from compass ``arm`` making ``turn`` from lane ``lane``."""
    for mv in locale.movements:
        if (
            locale.arm_ids[mv.approach_arm] == arm
            and mv.turn == turn
            and locale.lanes[mv.lanes[0]].index == lane
        ):
            return mv.id
    raise ConfigError(f"no {turn} movement from arm {arm} lane {lane} in this locale")


LTAP_GEOMETRY = GeometryConfig(
    junction="4way",
    layout_seed=0,
    rotation_deg=0.0,
    rsu_corner=0,  # NE
    parking_occupancy=0.0,
    parked_truck_share=0.0,
    parking_lots=0,
)
# Phases of a 4-way plan: N/S through, N/S left, E/W through, E/W left. The run starts
# as the N/S left arrow turns green and keeps it for the whole run.
_GREEN, _YELLOW, _ALL_RED = 20.0, 3.0, 2.0
LTAP_TRAFFIC = TrafficConfig(
    arrival_rate=0.0,
    cav_share=1.0,
    green_s=_GREEN,
    yellow_s=_YELLOW,
    all_red_s=_ALL_RED,
    left_green_s=60.0,
    signal_offset_s=_GREEN + _YELLOW + _ALL_RED,
    warmup_s=0.0,
    dt=0.05,
)
THREAT_SPEED = 13.0  # m/s
THREAT_WINDOW_S = 1.0


def ltap(visibility: Visibility, load: int, seed: int) -> Scenario:
    """LTAP/OD: the ego turns left from the south on its arrow; CAVs queue at the red
    lights of the east and north approaches."""
    ego = Placement(SOUTH, "left", 0, s_to_stop=30.0, speed=8.0, is_cav=True)
    slots: list[tuple[int, Turn, int, int]]
    slots = [(EAST, "straight", lane, k) for k in range(3) for lane in (0, 1)]
    slots += [(NORTH, "straight", lane, k) for k in range(3) for lane in (0, 1)]
    return _crossing("ltap", visibility, load, seed, ego, slots, LTAP_TRAFFIC)


# SCP: the run starts as the N/S through phase turns green and keeps it
SCP_TRAFFIC = replace(LTAP_TRAFFIC, green_s=60.0, left_green_s=20.0, signal_offset_s=0.0)


def scp(visibility: Visibility, load: int, seed: int) -> Scenario:
    """SCP (straight crossing paths): the ego goes straight through from the south on
    the N/S green; the same threat crosses from the west through its red, behind the
    same parked row and stopped queue; CAVs queue at the east approach's red and in
    the north approach's left-turn lane (its arrow is red)."""
    ego = Placement(SOUTH, "straight", 1, s_to_stop=30.0, speed=8.0, is_cav=True)
    slots: list[tuple[int, Turn, int, int]]
    slots = [(EAST, "straight", lane, k) for k in range(4) for lane in (0, 1)]
    slots += [(NORTH, "left", 0, k) for k in range(4)]
    return _crossing("scp", visibility, load, seed, ego, slots, SCP_TRAFFIC)


def _crossing(
    name: str,
    visibility: Visibility,
    load: int,
    seed: int,
    ego: Placement,
    slots: list[tuple[int, Turn, int, int]],
    traffic: TrafficConfig,
) -> Scenario:
    """A threat eastbound through its red across the ego's path at the LTAP junction
    (NE RSU); ``slots`` (arm, turn, lane, queue position) for the ``load`` CAVs."""
    if visibility not in ("occluded", "clear"):
        raise ConfigError(f"visibility must be occluded or clear, not {visibility!r}")
    if load not in range(0, len(slots) + 1):
        raise ConfigError(f"load must be 0..{len(slots)} CAVs, got {load}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x17A9]))
    threat = Placement(WEST, "straight", 1, s_to_stop=0.0, speed=THREAT_SPEED)
    queued = tuple(
        Placement(arm, turn, lane, 3.0 + 7.5 * k + float(rng.uniform(0.0, 1.5)), 0.0, is_cav=True)
        for arm, turn, lane, k in slots[:load]
    )
    occluders: tuple[Placement, ...] = ()
    geometry = LTAP_GEOMETRY
    if visibility == "occluded":
        # three vans parked at the west arm's south curb, on the ego's diagonal sight line
        geometry = replace(
            LTAP_GEOMETRY, parked_at=tuple((WEST, d, 1.0, "van") for d in (21.0, 28.0, 35.0))
        )
        # stopped at the red beside the threat's lane (inner eastbound): a van, a truck
        # and a van, on the RSU's sight line down the west arm
        occluders = (
            Placement(WEST, "straight", 0, 2.5, 0.0, VAN),
            Placement(WEST, "straight", 0, 10.5, 0.0, TRUCK),
            Placement(WEST, "straight", 0, 20.0, 0.0, VAN),
        )
    offset = float(rng.uniform(-THREAT_WINDOW_S / 2, THREAT_WINDOW_S / 2))
    sim = SimConfig(
        name=f"{name}-{visibility}-{load}",
        geometry=geometry,
        traffic=replace(traffic, max_cavs=max(load + 1, 1)),
    )
    return Scenario(name, visibility, load, seed, sim, ego, threat, offset, queued, occluders, 12.0)


# The truck crawls (a refuse or works truck); it starts with its rear just inside the
# edge's grid (47.7 m before the stop line), so that the ego's pass into the oncoming
# lane lies where the RSU-anchored world model reaches; the ego starts 23.5 m behind it.
LEAD_SPEED = 3.0  # m/s (11 km/h)
LEAD_BEFORE_STOP_M = 38.0  # the truck's front at the start, before the ego's stop line
EGO_BEFORE_STOP_M = 70.0  # the ego's front at the start


def overtake(visibility: Visibility, load: int, seed: int) -> Scenario:
    """Blind overtake: on the north approach a slow truck drives south in the inner lane
    with a van beside it at its speed; the ego (southbound, N/S green) comes up behind
    the truck, follows it, and overtakes through the oncoming inner lane, where a
    non-connected car comes north at 13 m/s across the junction — hidden from the ego
    by the truck. Seeds vary when the oncoming car would meet the free-driving ego
    head-on halfway through its pass, within the threat window.
    *occluded*: a bus at its stop in the oncoming car's outer lane also hides it from
    the RSU (NE pole) until 12 m before its stop line (it still crosses the junction in
    the RSU's view). CAVs queue at the east and west approaches' red."""
    if visibility not in ("occluded", "clear"):
        raise ConfigError(f"visibility must be occluded or clear, not {visibility!r}")
    slots: list[tuple[int, Turn, int, int]]
    slots = [(EAST, "straight", lane, k) for k in range(4) for lane in (0, 1)]
    slots += [(WEST, "straight", lane, k) for k in range(2) for lane in (0, 1)]
    if load not in range(0, len(slots) + 1):
        raise ConfigError(f"load must be 0..{len(slots)} CAVs, got {load}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x0E7A]))
    queued = tuple(
        Placement(arm, turn, lane, 3.0 + 7.5 * k + float(rng.uniform(0.0, 1.5)), 0.0, is_cav=True)
        for arm, turn, lane, k in slots[:load]
    )
    ego = Placement(NORTH, "straight", 0, s_to_stop=EGO_BEFORE_STOP_M, speed=8.0, is_cav=True)
    threat = Placement(SOUTH, "straight", 0, s_to_stop=0.0, speed=THREAT_SPEED)
    lead = Placement(NORTH, "straight", 0, LEAD_BEFORE_STOP_M, LEAD_SPEED, TRUCK)
    beside = TRUCK[0] / 2 - VAN[0] / 2  # the van centred beside the truck
    blockers: tuple[Placement, ...] = (
        Placement(NORTH, "straight", 1, LEAD_BEFORE_STOP_M + beside, LEAD_SPEED, VAN),
    )
    if visibility == "occluded":
        blockers += (Placement(SOUTH, "straight", 1, 6.0, 0.0, BUS),)
    offset = float(rng.uniform(-THREAT_WINDOW_S / 2, THREAT_WINDOW_S / 2))
    sim = SimConfig(
        name=f"overtake-{visibility}-{load}",
        geometry=LTAP_GEOMETRY,
        traffic=replace(SCP_TRAFFIC, max_cavs=max(load + 1, 1)),
    )
    return Scenario(
        "overtake", visibility, load, seed, sim, ego, threat, offset, queued, blockers, 14.0,
        lead,
    )  # fmt: skip


SCENARIOS = {"ltap": ltap, "scp": scp, "overtake": overtake}


def build(
    name: str, visibility: str, load: int, seed: int, world: str = CLOSED_LOOP_WORLD
) -> Scenario:
    """Scenario ``name``'s cell and seed in the simulator's ``world`` (``sim.presets``:
    "ideal", or "realistic" — the Pandar64 layouts, the realistic sensor model, street
    furniture, vehicles as parts with published sizes, gentle grades, CAV pose error and
    unsynchronised sweeps; the scenario's own placements, sizes and signal plan stay)."""
    from conductor.sim.presets import in_world

    if name not in SCENARIOS:
        raise ConfigError(f"unknown scenario {name!r}: one of {sorted(SCENARIOS)}")
    scenario = SCENARIOS[name](visibility, load, seed)  # type: ignore[arg-type]
    return replace(scenario, sim=in_world(scenario.sim, world))
