import numpy as np

from conductor.closedloop.runner import staged
from conductor.closedloop.scenarios import ltap
from conductor.closedloop.sensing import SweepEncoder, sense


def _coarse(scenario):
    from dataclasses import replace

    from conductor.sim.config import CAV_LIDAR, RSU_LIDAR

    sim = replace(
        scenario.sim,
        rsu_lidar=replace(RSU_LIDAR, channels=16, azimuth_steps=256),
        cav_lidar=replace(CAV_LIDAR, channels=16, azimuth_steps=256),
    )
    return replace(scenario, sim=sim)


def test_a_sweep_depends_on_the_scene_at_its_tick_not_on_the_sweeps_before_it():
    """Two runs of one scenario, one sensing every tick and one every other tick: their
    common ticks give identical sweeps; the next tick's sweep differs (its own noise)."""
    scenario = _coarse(ltap("clear", 1, seed=3))
    every, _, _ = staged(scenario, 40.0)
    other, _, _ = staged(scenario, 40.0)
    a = [sense(every)]
    every.traffic.step()
    a.append(sense(every))
    every.traffic.step()
    a.append(sense(every))
    b0 = sense(other)
    other.traffic.step()
    other.traffic.step()
    b2 = sense(other)
    for x, y in ((a[0], b0), (a[2], b2)):
        for sx, sy in zip(x.agents, y.agents, strict=True):
            assert np.array_equal(sx.cloud.xyz, sy.cloud.xyz)
            assert np.array_equal(sx.cloud.intensity, sy.cloud.intensity)
    assert not np.array_equal(a[0].agents[0].cloud.xyz, a[1].agents[0].cloud.xyz)


def test_the_encoder_runs_each_distinct_sweep_once(scene):
    _, _, model, _ = scene
    scenario = _coarse(ltap("clear", 1, seed=3))
    sim, _, _ = staged(scenario, 40.0)
    encoder = SweepEncoder(model)
    frame = sense(sim)
    first = encoder.encode(frame)
    assert encoder.misses == len(frame.agents) and encoder.hits == 0
    again = encoder.encode(sense(sim))  # the same tick: the same sweeps
    assert encoder.hits == len(frame.agents)
    for x, y in zip(first, again, strict=True):
        assert x is y
    sim.traffic.step()
    moved = encoder.encode(sense(sim))
    assert encoder.misses == 2 * len(frame.agents)
    assert moved[0].message.t_sense > first[0].message.t_sense
    # each agent's own boxes are those of its own forward pass, in the locale frame
    for s, scan in zip(first, frame.agents, strict=True):
        assert s.message.agent_id == scan.agent.agent_id
        assert s.detections.t_sense == scan.cloud.t_sense


def test_the_memo_is_bounded(scene):
    _, _, model, _ = scene
    scenario = _coarse(ltap("clear", 0, seed=3))
    sim, _, _ = staged(scenario, 40.0)
    encoder = SweepEncoder(model, max_entries=3)
    for _ in range(3):
        encoder.encode(sense(sim))
        sim.traffic.step()
    assert len(encoder._memo) == 3 and encoder.misses == 3 * 2


def test_a_bf16_encoder_finds_the_boxes_the_fp32_one_finds():
    """The closed loop's fast encoder (``--encoder-dtype bf16``) on one real sweep: the
    same detections, centres within a few centimetres."""
    from conductor.closedloop.sensing import shipped_encoder

    scenario = ltap("clear", 1, seed=3)
    sim, _, _ = staged(scenario, 40.0)
    frame = sense(sim)
    fp32 = shipped_encoder(scenario, "fp32").encode(frame)
    bf16 = shipped_encoder(scenario, "bf16")
    assert bf16.model.config.encoder_dtype == "bf16"
    found = bf16.encode(frame)
    boxes = 0
    for a, b in zip(fp32, found, strict=True):
        assert a.message.payload != b.message.payload  # it did run in bf16
        ka, kb = a.detections.boxes, b.detections.boxes
        assert len(ka) == len(kb)
        if len(ka):
            gap = np.linalg.norm(ka[:, None, :2] - kb[None, :, :2], axis=2).min(axis=1)
            assert gap.max() < 0.1
        boxes += len(ka)
    assert boxes > 0


def test_encoders_with_other_options_keep_their_own_and_the_edge_runs_on_the_encoders_model():
    """Options go on a view of the process's one shipped model: building a second
    encoder never changes the first's, nor the shipped model a later user loads."""
    from conductor.closedloop.edge_source import edge_source, late_source
    from conductor.closedloop.sensing import shipped_encoder
    from conductor.eval.edge_setup import shipped_models

    scenario = ltap("clear", 1, seed=3)
    shipped = shipped_models(scenario.sim, scenario.seed)[0]
    before = shipped.config
    fp32 = shipped_encoder(scenario, "fp32", "bilinear", False, "on")
    bf16 = shipped_encoder(scenario, "bf16", "nearest", True, "off")
    assert fp32.model.config.encoder_dtype == "fp32" and fp32.model.config.uplink_boxes
    assert bf16.model.config.encoder_dtype == "bf16" and bf16.model.config.lattice
    assert bf16.model.config.warp_sampling == "nearest" and not bf16.model.config.refine_boxes
    assert shipped.config == before
    edge = edge_source("joint", scenario.sim, scenario.seed, encoder=bf16)
    assert edge.engine.pipeline.perception is bf16.model
    late = late_source("late", scenario.sim, scenario.seed, encoder=fp32)
    assert late.pipeline.perception is fp32.model
