import pytest

from conductor.closedloop.runner import threat_sight_lines
from conductor.closedloop.scenarios import SCENARIOS, build, ltap
from conductor.core.errors import ConfigError
from conductor.sim.presets import world_of


@pytest.mark.parametrize("world", ["ideal", "realistic"])
@pytest.mark.parametrize("name", ["ltap", "scp"])
@pytest.mark.parametrize("before_stop", [35.0, 25.0, 15.0, 8.0])
def test_the_occluders_block_the_rsu_and_the_ego_only_in_the_occluded_cell(
    name, before_stop, world
):
    """The threat inside the edge's grid on its way to the junction: in the occluded
    cell the stopped queue hides it from the RSU and the parked vans from the ego; in
    the clear cell the RSU sees it all the way and the ego from 25 m out — in the
    realistic world too (its street furniture hides nothing the scenario relies on)."""
    rsu, ego = threat_sight_lines(build(name, "occluded", 4, 0, world), before_stop)
    assert rsu and ego
    rsu, ego = threat_sight_lines(build(name, "clear", 4, 0, world), before_stop)
    assert not rsu
    assert not ego or before_stop > 25.0


@pytest.mark.parametrize("name", ["ltap", "scp"])
def test_the_seed_moves_the_threat_within_its_window_and_the_queue_within_its_lanes(name):
    a, b = SCENARIOS[name]("clear", 12, 1), SCENARIOS[name]("clear", 12, 2)
    assert a.threat_offset_s != b.threat_offset_s
    assert abs(a.threat_offset_s) <= 0.5 and abs(b.threat_offset_s) <= 0.5
    assert len(a.queued) == 12 and a.queued != b.queued
    assert SCENARIOS[name]("clear", 12, 1) == a  # reproducible from its seed


def test_in_the_occluded_cell_nobody_sees_the_threat_until_it_is_close():
    """The union of the agents' lines of sight (the RSU, the queued CAVs, the ego): the
    occluded cell hides the threat 25 m out and shows it 8 m out; the clear cell
    shows it at both."""
    from conductor.closedloop.runner import seen_by_any_agent, staged

    def seen(visibility, before_stop):
        sim, _, threat = staged(ltap(visibility, 4, 0), before_stop)
        objects = sim.objects()
        return bool(seen_by_any_agent(sim, objects)[objects.ids == threat.id][0])

    assert not seen("occluded", 25.0) and seen("occluded", 8.0)
    assert seen("clear", 25.0) and seen("clear", 8.0)


@pytest.mark.parametrize("world", ["ideal", "realistic"])
@pytest.mark.parametrize("before_stop", [40.0, 30.0, 20.0])
def test_in_the_overtake_the_truck_hides_the_oncoming_car_and_the_bus_hides_it_from_the_rsu(
    before_stop, world
):
    """The oncoming car on its way to the junction: the truck the ego follows blocks the
    ego's view of it in both cells, up to the junction; the bus at its stop blocks the
    RSU's only in the occluded one, until the car is close to its stop line."""

    def make(visibility, load, seed):
        return build("overtake", visibility, load, seed, world)

    assert threat_sight_lines(make("occluded", 4, 0), before_stop) == (True, True)
    assert threat_sight_lines(make("clear", 4, 0), before_stop) == (False, True)
    assert threat_sight_lines(make("occluded", 4, 0), 3.0) == (False, True)


def test_a_scenario_in_the_realistic_world_keeps_its_cast_and_changes_its_sensors():
    ideal, real = build("scp", "occluded", 4, 3), build("scp", "occluded", 4, 3, "realistic")
    assert world_of(ideal.sim) == "ideal" and world_of(real.sim) == "realistic"
    assert real.sim.localization.sigma_xy > 0 and ideal.sim.localization.sigma_xy == 0
    assert (real.ego, real.threat, real.queued, real.occluders, real.threat_offset_s) == (
        ideal.ego, ideal.threat, ideal.queued, ideal.occluders, ideal.threat_offset_s
    )  # fmt: skip
    assert real.sim.geometry == ideal.sim.geometry and real.sim.traffic == ideal.sim.traffic
    with pytest.raises(ConfigError, match="unknown scenario"):
        build("merge", "clear", 4, 0)
    with pytest.raises(ConfigError, match="unknown world"):
        build("scp", "clear", 4, 0, "cartoon")
