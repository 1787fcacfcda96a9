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


def test_without_braking_the_ego_and_the_threat_would_meet():
    """The seeds place the threat so that the ego's free run meets it: a planner that
    never sees it (the world model never arrives) collides on every seed tried."""
    for seed in range(3):
        blind = run(ltap("clear", 0, seed), OracleSource(5.0), "oracle")
        assert blind.collision and blind.collided_with == blind.threat_id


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
    from dataclasses import replace

    from conductor.closedloop.edge_source import EdgeSource
    from conductor.edge.engine import ReplayEngine
    from conductor.eval.edge_setup import build_pipeline
    from conductor.network.aoi import AoIModel
    from conductor.sim.config import CAV_LIDAR, RSU_LIDAR

    _, _, model, predictor = scene
    base = ltap("clear", 2, seed=0)
    coarse = replace(
        base.sim,
        rsu_lidar=replace(RSU_LIDAR, channels=16, azimuth_steps=256),
        cav_lidar=replace(CAV_LIDAR, channels=16, azimuth_steps=256),
    )
    scenario = replace(base, sim=coarse, duration_s=1.0)
    pipeline = build_pipeline(model, predictor, "static-all", 0, timing="modelled")
    source = EdgeSource(model, ReplayEngine(pipeline, np.random.default_rng(0), AoIModel()))
    result = run(scenario, source, "static")
    assert source.published >= 8  # one update per 100 ms (a cycle may be skipped)
    used = [t.aoi_ms for t in result.ticks if np.isfinite(t.aoi_ms)]
    assert used and min(used) > 0.0  # never fresher than the composed pipeline allows
    assert len(result.ticks) == 20 or result.collision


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
        def __init__(self, inner):
            self.inner = inner

        def publish(self, sim, t):
            wm, at = self.inner.publish(sim, t)
            tracks = replace(wm.tracks, ids=wm.tracks.ids + 10_000)
            forecast = replace(wm.forecast, track_ids=wm.forecast.track_ids + 10_000)
            return replace(wm, tracks=tracks, forecast=forecast), at

    scenario = replace(ltap("clear", 0, seed=4), duration_s=4.0)
    plain = run(scenario, OracleSource(0.2), "oracle")
    shifted = run(scenario, Renumbered(OracleSource(0.2)), "oracle")
    first = [next(t.t for t in r.ticks if t.threat_known) for r in (plain, shifted)]
    assert first[0] == pytest.approx(first[1])
