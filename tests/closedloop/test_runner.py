import numpy as np
import pytest

from conductor.closedloop.runner import OracleSource, run
from conductor.closedloop.scenarios import ltap
from conductor.core.errors import ConfigError


def test_a_fresh_oracle_world_model_avoids_the_threat_and_a_very_late_one_does_not():
    """LTAP/OD, clear, 4 queued CAVs: the threat runs its red towards the ego's path.
    With the ground truth delivered at once the ego brakes, yields and goes on; with
    it delivered 3 s late the threat is first seen when braking no longer helps."""
    scenario = ltap("clear", 4, seed=0)
    fresh = run(scenario, OracleSource(0.0), "oracle")
    assert not fresh.collision and fresh.false_brakes == 0
    ticks = fresh.ticks
    assert any(t.brake for t in ticks)  # it had to brake ...
    assert ticks[-1].ego_s > ticks[0].ego_s + 40.0  # ... and then went on through
    first_known = next(t for t in ticks if t.threat_known)
    first_brake = next(t for t in ticks if t.brake)
    assert first_known.t <= first_brake.t
    assert np.nanmax([t.aoi_ms for t in ticks]) < 100.0 + 1e-6  # published every 100 ms

    late = run(scenario, OracleSource(3.0), "oracle")
    assert late.collision and late.collided_with == late.threat_id
    assert min(t.aoi_ms for t in late.ticks if np.isfinite(t.aoi_ms)) >= 3000.0 - 1e-6


def test_the_signal_aware_ego_trusts_the_red_light_until_the_threat_cannot_stop():
    """A 1 s old Oracle world model: the authors' planner brakes as soon as the threat's
    forecast meets the ego's path; the signal-aware one keeps going while the threat
    could still stop at its red at 4 m/s², so it brakes later and closer, and at 1.7 s
    of delay, which the authors' planner survives, it collides: the world model's age
    now comes out of the ego's braking reserve."""
    from conductor.closedloop.planner import planner_config

    scenario = ltap("clear", 4, seed=0)

    def runs(delay: float):
        return {
            name: run(scenario, OracleSource(delay), "oracle", planner_config(name))
            for name in ("authors", "signal-aware")
        }

    old = runs(1.0)
    first = {n: next(t.t for t in r.ticks if t.brake) for n, r in old.items()}
    assert first["signal-aware"] > first["authors"] + 0.2
    assert not any(r.collision for r in old.values())
    ttc = {n: min(t.true_ttc for t in r.ticks) for n, r in old.items()}
    assert ttc["signal-aware"] < ttc["authors"]
    late = runs(1.7)
    assert not late["authors"].collision and late["signal-aware"].collision


def test_a_planner_that_reads_forecasts_as_present_pays_the_age_in_position():
    """SCP seed 0 (a dev seed), the ego straight through at ≈ 13 m/s: with a 300 ms old
    Oracle world model the authors' planner, which re-indexes each forecast by its age,
    brakes in time; the same planner reading each forecast's first point as the present
    sees the threat 13 m/s × 0.3 s ≈ 4 m short of where it is, so late that the ego
    expects to clear the crossing ahead of it: it never brakes and collides (the
    paper's derivation of its 300 ms bound). With a fresh world model (published every
    100 ms, so at most that old) both avoid it."""
    from conductor.closedloop.planner import planner_config
    from conductor.closedloop.scenarios import scp

    scenario = scp("clear", 4, seed=0)

    def go(name: str, delay: float):
        return run(scenario, OracleSource(delay), "oracle", planner_config(name))

    indexed, stale = go("authors", 0.3), go("authors-stale", 0.3)
    assert not indexed.collision and stale.collision
    assert stale.collided_with == stale.threat_id
    assert any(t.brake for t in indexed.ticks) and not any(t.brake for t in stale.ticks)
    assert min(t.conflict_ttc for t in stale.ticks) == np.inf  # no conflict ever seen
    assert not any(go(name, 0.0).collision for name in ("authors", "authors-stale"))
    # the default vehicle side with the same one change pays the age the same way
    default, default_stale = go("signal-aware-cv", 0.3), go("signal-aware-cv-stale", 0.3)
    assert not default.collision and default_stale.collision
    assert not go("signal-aware-cv-stale", 0.0).collision


@pytest.mark.parametrize("name", ["ltap", "scp", "overtake"])
def test_without_braking_the_ego_and_the_threat_would_meet(name):
    """The seeds place the threat so that the ego's free run meets it: a planner that
    never sees it (the world model never arrives) collides on every seed tried, and
    one that sees it at once does not."""
    from conductor.closedloop.scenarios import SCENARIOS

    for seed in range(3):
        blind = run(SCENARIOS[name]("clear", 0, seed), OracleSource(5.0), "oracle")
        assert blind.collision and blind.collided_with == blind.threat_id
    seeing = run(SCENARIOS[name]("clear", 0, 0), OracleSource(0.0), "oracle")
    assert not seeing.collision


def test_an_informed_ego_follows_the_slow_truck_and_passes_once_the_oncoming_car_has():
    """The blind overtake with a fresh world model: the ego slows behind the crawling
    truck without stopping, pulls out only after the oncoming car has gone by, drives
    3.5 m left of its lane beside the truck, and is back in its lane ahead of it."""
    from conductor.closedloop.metrics import summary
    from conductor.closedloop.scenarios import overtake

    result = run(overtake("clear", 0, 0), OracleSource(0.0), "oracle", record=True)
    assert summary(result)["success"] and not result.collision
    assert min(t.ego_speed for t in result.ticks) > 2.0  # it never stops
    lane_x = result.snapshots[0].boxes[result.snapshots[0].ids == result.ego_id][0, 0]

    def at(k, vid):
        snap = result.snapshots[k]
        return snap.boxes[snap.ids == vid][0]

    offsets = [abs(at(k, result.ego_id)[0] - lane_x) for k in range(len(result.snapshots))]
    out = int(np.argmax(np.array(offsets) > 1.0))
    assert at(out, result.threat_id)[1] > at(out, result.ego_id)[1]  # the car is past it
    assert max(offsets) == pytest.approx(3.5, abs=0.05) and offsets[-1] < 0.05
    ego_end = at(len(offsets) - 1, result.ego_id)
    last = result.snapshots[-1]
    truck = last.boxes[np.argmax(last.boxes[:, 3])]  # the longest box: the truck
    assert ego_end[1] + ego_end[3] / 2 < truck[1] - truck[3] / 2  # ahead of it (south)


def test_the_radar_lead_replaces_tracks_on_its_footprint_but_not_the_car_beside_it():
    from conductor.closedloop.overtake import RADAR_TRACK_ID
    from conductor.closedloop.planner import Obstacle, Planner
    from conductor.closedloop.runner import _lead_state, _Manoeuvre, _place_actors, _place_ego
    from conductor.closedloop.scenarios import movement_of, overtake
    from conductor.sim.simulator import LocaleSimulator

    scenario = overtake("clear", 0, 0)
    sim = LocaleSimulator(scenario.sim, 0)
    ego, route = _place_ego(sim, scenario)
    lead = _place_actors(sim, scenario)
    threat = scenario.threat
    m = movement_of(sim.locale, threat.arm, threat.turn, threat.lane)
    drive = _Manoeuvre(sim, ego, lead, Planner(route), m)
    x, y = _lead_state(sim, lead).xy
    on_it = Obstacle(5, 0.0, 0.1, np.array([[[x, y + 3.0]]]))  # the truck, 3 m off
    beside = Obstacle(6, 0.0, 0.1, np.array([[[x + 3.5, y - 1.0]]]))  # the oncoming lane
    out = drive.obstacles(0.0, [on_it, beside])
    assert [ob.track_id for ob in out] == [6, RADAR_TRACK_ID]
    radar = out[-1].positions(np.array([0.0, 1.0]), 1)[0]
    assert np.hypot(*(radar[1] - radar[0])) == pytest.approx(lead.v)  # its measured speed


def test_bad_scenarios_are_config_errors():
    with pytest.raises(ConfigError):
        ltap("foggy", 4, 0)
    with pytest.raises(ConfigError):
        ltap("clear", 40, 0)
    with pytest.raises(ConfigError):
        OracleSource(-0.1)


def test_an_edge_method_drives_on_the_pipelines_world_models(scene):
    """The edge path end to end on a tiny world and untrained tiny models: every
    100 ms the simulator senses, the contributors encode, the engine runs the policy's
    pipeline, and the ego reads world models whose age is the composed AoI."""

    from conductor.closedloop.edge_source import EdgeSource
    from conductor.closedloop.sensing import SweepEncoder
    from conductor.edge.engine import ReplayEngine
    from conductor.eval.edge_setup import build_pipeline
    from conductor.network.aoi import AoIModel

    _, _, model, predictor = scene
    scenario = _tiny_ltap()
    encoder = SweepEncoder(model)

    def once():
        pipeline = build_pipeline(model, predictor, "static-all", 0, timing="modelled")
        engine = ReplayEngine(pipeline, np.random.default_rng(0), AoIModel())
        source = EdgeSource(encoder, engine)
        return source, run(scenario, source, "static")

    source, result = once()
    assert source.published >= 8  # one update per 100 ms (a cycle may be skipped)
    used = [t.aoi_ms for t in result.ticks if np.isfinite(t.aoi_ms)]
    assert used and min(used) > 0.0  # never fresher than the composed pipeline allows
    assert len(result.ticks) == 20 or result.collision
    # the same run again on the shared encoder: every sweep is a memo hit, same run
    misses = encoder.misses
    _, again = once()
    assert encoder.misses == misses and encoder.hits >= misses
    assert again.ticks == result.ticks


def _tiny_ltap(visibility="clear", load=2, seed=0, duration_s=1.0):
    from dataclasses import replace

    from conductor.sim.config import CAV_LIDAR, RSU_LIDAR

    base = ltap(visibility, load, seed)
    coarse = replace(
        base.sim,
        rsu_lidar=replace(RSU_LIDAR, channels=16, azimuth_steps=256),
        cav_lidar=replace(CAV_LIDAR, channels=16, azimuth_steps=256),
    )
    return replace(base, sim=coarse, duration_s=duration_s)


@pytest.mark.parametrize("method", ["late", "late-paper", "late-wbf", "ego-only"])
def test_object_level_methods_publish_from_their_agents_sweeps(scene, method):
    """Late fusion merges every agent's own boxes at the edge 50 ms after each 10 Hz
    sweep (late-paper: every agent re-senses each 50 ms tick; late-wbf: the same by
    weighted box fusion); ego-only tracks the
    ego's alone, on board: its world models list only the ego, their age the
    detector's and the tracking and prediction time (no radio)."""
    from conductor.closedloop.late_source import LateSource
    from conductor.closedloop.sensing import SweepEncoder
    from conductor.eval.edge_setup import build_pipeline
    from conductor.network.aoi import AoIModel

    _, _, model, predictor = scene
    scenario = _tiny_ltap()
    pipeline = build_pipeline(model, predictor, "static-all", 0, timing="modelled")
    seen: list = []
    paper = method == "late-paper"
    source = LateSource(
        SweepEncoder(model), pipeline, AoIModel(), np.random.default_rng(0),
        method == "ego-only", sense_period_s=0.05 if paper else 0.1,
        merge="wbf" if method == "late-wbf" else "nms",
    )  # fmt: skip
    publish = source.publish

    def spy(sim, t, ego_id):
        out = publish(sim, t, ego_id)
        if out is not None:
            seen.append((t, ego_id, out))
        return out

    source.publish = spy  # type: ignore[method-assign]
    result = run(scenario, source, method)
    assert len(result.ticks) == 20 or result.collision
    # every 50 ms tick (late-paper) or every other one, a lost list or downlink aside
    assert 15 <= len(seen) <= 20 if paper else 8 <= len(seen) <= 10
    sensed = {round(t / 0.05) for t, _, _ in seen}
    assert paper or all(tick % 2 == 0 for tick in sensed)  # on the LiDARs' 10 Hz grid
    agents = 1 if method == "ego-only" else len(scenario.queued) + 2  # + the RSU, the ego
    assert source.encoder.misses <= (20 if paper else 10) * agents  # sweeps encoded
    for t, ego_id, (world, arrives) in seen:
        assert world.t_represent == pytest.approx(t) and arrives > t
        ids = world.selected_ids.tolist()
        if method == "ego-only":
            assert ids == [ego_id] and arrives - t < 0.15  # detector + tracking + prediction
        else:
            assert len(ids) >= 2 and len(set(ids)) == len(ids)


def test_a_recorded_run_animates_one_frame_per_two_ticks(tmp_path):
    from dataclasses import replace

    from PIL import Image

    from conductor.closedloop.animation import animate

    scenario = replace(ltap("occluded", 2, seed=1), duration_s=1.0)
    result = run(scenario, OracleSource(0.3), "oracle", record=True)
    assert len(result.snapshots) == len(result.ticks) == 20
    assert any(len(s.forecasts) for s in result.snapshots[6:])  # world models arrived
    path = animate(result, tmp_path / "run.gif")
    assert Image.open(path).n_frames == 10
    with pytest.raises(ConfigError):
        animate(run(scenario, OracleSource(0.3), "oracle"), tmp_path / "x.gif")


def test_the_threat_is_found_in_a_world_model_by_position_when_ids_differ():
    """An edge's tracker numbers its own tracks: the Oracle's world models with every
    id shifted still show when the threat is first known, and at the same tick."""
    from dataclasses import replace

    class Renumbered:
        period_s = 0.1

        def __init__(self, inner):
            self.inner = inner

        def own_detections(self):
            return None

        def publish(self, sim, t, ego_id):
            wm, at = self.inner.publish(sim, t, ego_id)
            tracks = replace(wm.tracks, ids=wm.tracks.ids + 10_000)
            forecast = replace(wm.forecast, track_ids=wm.forecast.track_ids + 10_000)
            return replace(wm, tracks=tracks, forecast=forecast), at

    scenario = replace(ltap("clear", 0, seed=4), duration_s=4.0)
    plain = run(scenario, OracleSource(0.2), "oracle")
    shifted = run(scenario, Renumbered(OracleSource(0.2)), "oracle")
    first = [next(t.t for t in r.ticks if t.threat_known) for r in (plain, shifted)]
    assert first[0] == pytest.approx(first[1])


def test_a_brake_is_false_only_when_no_real_object_matches_what_was_braked_for():
    """A track of a real vehicle, 2.6 m off its centre and with a forecast that puts
    the conflict 3.5 m off its lane, is still a brake for something real; a phantom
    more than 2 m from every footprint is not, even "moving" through a parked car."""
    from conductor.closedloop.planner import Obstacle
    from conductor.closedloop.runner import _has_counterpart

    boxes = np.zeros((3, 7), np.float32)
    boxes[:, 3:6] = (4.6, 1.9, 1.5)
    boxes[0, :2] = (0.0, 0.0)  # the ego
    boxes[1, :2] = (-20.0, -14.0)  # the threat, east at 13 m/s
    boxes[2, :2] = (-43.0, -10.0)  # parked
    vel = np.zeros((3, 3), np.float32)
    vel[1, 0] = 13.0
    t = 5.0
    steps = np.arange(30)[:, None] * 0.1
    # the threat's track, 0.2 s old, drifting north in its forecast
    track = (-25.0 + 13.0 * steps[:, 0], -13.0 + 2.0 * steps[:, 0])
    real = Obstacle(8, t - 0.2, 0.1, np.stack(track, axis=1)[None])
    where = (-9.6, -10.5)  # 3.5 m north of where the threat will be
    others = boxes[1:], vel[1:, :2]  # the ego is nobody's counterpart
    assert _has_counterpart(real, where, t, *others)
    phantom = Obstacle(9, t - 0.1, 0.1, (np.array([-50.0, -10.0]) + steps * [6.0, 0.3])[None])
    assert not _has_counterpart(phantom, (-32.0, -9.2), t, *others)
    assert not _has_counterpart(real, where, t, boxes[:0], vel[:0, :2])  # nobody there


def test_a_false_brake_on_a_cyclist_seen_as_a_car_is_told_apart_from_a_phantom():
    from types import SimpleNamespace

    from conductor.closedloop.planner import Obstacle
    from conductor.closedloop.runner import judge_brake

    boxes = np.zeros((2, 7), np.float32)
    boxes[:, 3:6] = (4.6, 1.9, 1.5)
    boxes[1, :2] = (-20.0, -14.0)  # the threat
    vel = np.zeros((2, 3), np.float32)
    objects = SimpleNamespace(ids=np.array([1, 2]), boxes=boxes, velocities=vel)
    rider = np.array([[-18.5, -25.5, 1.0, 1.8, 0.6, 1.7, np.pi / 2]])
    walkers = (rider, np.array([[0.0, 4.3]]))
    steps = np.arange(30)[:, None] * 0.1
    ghost = Obstacle(8, 1.8, 0.1, (np.array([-19.4, -26.5]) + steps * [1.6, 1.1])[None])
    assert judge_brake(ghost, (-15.0, -22.0), 1.8, objects, 1, walkers) == (True, True)
    far = (rider + [30.0, 0, 0, 0, 0, 0, 0], walkers[1])
    assert judge_brake(ghost, (-15.0, -22.0), 1.8, objects, 1, far) == (True, False)
    # a brake on the ego's own box is false even with nobody else about
    mine = Obstacle(9, 1.8, 0.1, np.zeros((1, 30, 2)))
    assert judge_brake(mine, (0.0, 0.0), 1.8, objects, 1, far) == (True, False)
    real = Obstacle(10, 1.8, 0.1, (np.array([-20.0, -14.0]) + steps * [0.0, 0.0])[None])
    assert judge_brake(real, (-20.0, -14.0), 1.8, objects, 1, walkers) == (False, False)


def test_the_cmp_arm_fuses_the_egos_neighbours_on_its_own_canvas(scene):
    """Per-AV fusion: the ego anchors, the RSU is never fused, the world model is the
    ego's own (no downlink: younger than the edge's cycle plus the radio)."""
    from conductor.closedloop.cmp_source import CmpSource
    from conductor.closedloop.sensing import SweepEncoder

    _, _, model, predictor = scene
    scenario = _tiny_ltap(load=2)
    source = CmpSource(SweepEncoder(model), predictor, seed=0)
    seen = []
    publish = source.publish

    def spy(sim, t, ego_id):
        out = publish(sim, t, ego_id)
        if out is not None:
            seen.append((ego_id, out))
        return out

    source.publish = spy  # type: ignore[method-assign]
    result = run(scenario, source, "cmp")
    assert len(result.ticks) == 20 or result.collision
    assert len(seen) >= 8
    rsu = 0
    for ego_id, (world, arrives) in seen:
        ids = world.selected_ids.tolist()
        assert ids[0] == ego_id and rsu not in ids and len(ids) == 3  # the ego + 2 CAVs
        assert arrives > world.t_represent


def test_the_mirror_rule_checks_a_red_runner_whose_forecast_stops():
    """Ground truth with every forecast held where the vehicle is (a predictor sure
    that everyone stops): the signal-aware ego believes the red-runner's forecast once
    the threat can no longer stop, so nothing ever meets its path and it collides;
    ``signal-aware-cv`` also checks the threat going on at its tracked speed, brakes
    and does not."""
    from dataclasses import dataclass, replace

    from conductor.closedloop.planner import planner_config
    from conductor.closedloop.runner import FORECAST_STEPS

    @dataclass
    class Stopping:
        period_s: float = OracleSource().period_s

        def own_detections(self):
            return None

        def publish(self, sim, t, ego_id):
            wm, at = OracleSource(0.0).publish(sim, t, ego_id)
            held = np.repeat(wm.tracks.boxes[:, None, None, :2], FORECAST_STEPS, axis=2)
            forecast = replace(wm.forecast, trajectories=held.astype(np.float32))
            return replace(wm, forecast=forecast), at

    scenario = ltap("clear", 4, seed=0)
    plain = run(scenario, Stopping(), "oracle", planner_config("signal-aware"))
    mirror = run(scenario, Stopping(), "oracle", planner_config("signal-aware-cv"))
    assert plain.collision and plain.collided_with == plain.threat_id
    assert not mirror.collision and any(t.brake for t in mirror.ticks)
    assert mirror.false_brakes == 0
