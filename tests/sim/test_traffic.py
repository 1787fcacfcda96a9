import numpy as np
import pytest

from conductor.core.geometry import bev_iou
from conductor.sim.config import GeometryConfig, TrafficConfig
from conductor.sim.locale_map import build_locale
from conductor.sim.signals import Light, build_signal_plan
from conductor.sim.traffic import Traffic


def _world(junction, traffic, seed=0):
    locale = build_locale(GeometryConfig(junction=junction), np.random.default_rng(seed))
    signals = build_signal_plan(locale, traffic)
    return locale, signals, Traffic(locale, signals, traffic, np.random.default_rng(seed))


@pytest.mark.parametrize("junction", ["4way", "T"])
@pytest.mark.parametrize("protected", [True, False])
def test_phases_never_combine_conflicting_movements(junction, protected):
    traffic = TrafficConfig(protected_left=protected)
    locale = build_locale(GeometryConfig(junction=junction), np.random.default_rng(0))
    plan = build_signal_plan(locale, traffic)
    covered = set()
    for phase in plan.phases:
        ms = sorted(phase.movements)
        covered |= set(ms) | set(phase.permissive)
        for i in ms:
            for j in ms:
                assert not locale.conflicts[i, j]
    assert covered == {m.id for m in locale.movements}


@pytest.mark.parametrize("junction", ["4way", "T"])
def test_no_overlaps_over_60_seconds(junction, busy_traffic):
    _, _, traffic = _world(junction, busy_traffic)
    seen = set()
    for _ in range(600):
        traffic.step()
        state = traffic.state()
        seen |= set(state.ids.tolist())
        iou = bev_iou(state.boxes, state.boxes)
        np.fill_diagonal(iou, 0.0)
        assert iou.max(initial=0.0) == 0.0, f"overlap at t={traffic.t:.1f}"
    # Vehicles were born and left during the minute.
    assert len(seen) > len(traffic.vehicles) + 10


@pytest.mark.parametrize("junction", ["4way", "T"])
def test_signals_are_respected(junction, busy_traffic):
    locale, signals, traffic = _world(junction, busy_traffic, seed=1)
    entered = 0
    for _ in range(900):
        before = {v.id: v.s + v.length / 2 for v in traffic.vehicles}
        lights = signals.state(traffic.t)
        committed = {v.id for v in traffic.vehicles if v.committed}
        traffic.step()
        for v in traffic.vehicles:
            stop = traffic.path(v.movement).stop_s
            front_before = before.get(v.id)
            if front_before is not None and front_before < stop <= v.s + v.length / 2:
                entered += 1
                light = Light(int(lights[v.movement]))
                # Entering on red is never allowed; on yellow only when committed.
                assert light != Light.RED
                if light == Light.YELLOW:
                    assert v.id in committed or front_before > stop - 30
    assert entered > 20


def test_permissive_lefts_yield_and_complete(busy_traffic):
    locale, _, traffic = _world(
        "4way", TrafficConfig(arrival_rate=0.1, protected_left=False, warmup_s=30.0)
    )
    through = set()
    for _ in range(900):
        traffic.step()
        for v in traffic.vehicles:
            if (
                locale.movements[v.movement].turn == "left"
                and v.s > traffic.path(v.movement).exit_s
            ):
                through.add(v.id)
    assert len(through) >= 4  # left turners do get through with no protected phase


def test_spawning_is_seeded(busy_traffic):
    a = _world("T", busy_traffic, seed=5)[2].state()
    b = _world("T", busy_traffic, seed=5)[2].state()
    c = _world("T", busy_traffic, seed=6)[2].state()
    np.testing.assert_array_equal(a.boxes, b.boxes)
    assert a.boxes.shape != c.boxes.shape or not np.array_equal(a.boxes, c.boxes)


def test_a_faster_limit_gives_faster_desired_speeds():
    # The desired-speed draw follows the limit: a 28 m/s arterial reaches 28 m/s
    # (the AoI bound's speed rule is tested on it), 50 km/h keeps its [6, 18] m/s.
    for limit, lo, hi in ((28.0, 19.0, 36.4), (13.9, 6.0, 18.0)):
        traffic = TrafficConfig(arrival_rate=0.3, speed_limit=limit, warmup_s=10.0)
        sim = _world("4way", traffic, seed=3)[2]
        desired = np.array([v.v_desired for v in sim.vehicles])
        assert len(desired) > 5
        assert lo <= desired.min() and desired.max() <= hi
        assert abs(np.median(desired) - 0.95 * limit) < 1.5


def test_a_signal_offset_gives_a_free_flowing_major_road():
    """A long green with the run starting mid-phase: the queue of the first phase's
    approaches discharged during the warm-up, so their vehicles move at the limit for
    the whole run; without the offset the run starts as that queue begins to move."""

    def speeds(offset):
        traffic = TrafficConfig(
            arrival_rate=0.08, speed_limit=28.0, green_s=300.0, signal_offset_s=offset,
            warmup_s=150.0,
        )  # fmt: skip
        locale = build_locale(
            GeometryConfig(junction="4way"), np.random.default_rng(0), speed_limit=28.0
        )
        signals = build_signal_plan(locale, traffic)
        sim = Traffic(locale, signals, traffic, np.random.default_rng(0))
        assert signals.phase_at(0.0) == (0, Light.GREEN)
        first = signals.phases[0].movements
        top = []
        while sim.t < 10.0:
            sim.step()
            if sim.t >= 0.0:
                v = [veh.v for veh in sim.vehicles if veh.movement in first]
                top.append(np.median(v))
        return np.median(top)

    assert speeds(150.0) > 22.0
    assert speeds(0.0) < 12.0


def test_the_shipped_arterial_config_loads_onto_a_preset():
    from pathlib import Path

    from conductor.core.config import load_toml
    from conductor.sim.config import SimConfig
    from conductor.sim.presets import preset

    path = Path(__file__).parents[2] / "configs" / "arterial-28.toml"
    config = load_toml(SimConfig, path, base=preset("locale-a"))
    assert config.traffic.speed_limit == 28.0 and config.traffic.signal_offset_s == 150.0
    assert config.geometry == preset("locale-a").geometry
