"""Shared fixtures: tiny simulator configs that run in well under a second."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conductor.sim.config import CAV_LIDAR, RSU_LIDAR, SimConfig, TrafficConfig
from conductor.sim.presets import LOCALE_B
from conductor.sim.simulator import LocaleSimulator


@pytest.fixture
def tiny_config() -> SimConfig:
    """locale-b geometry with a coarse LiDAR and a short warm-up."""
    return replace(
        LOCALE_B,
        name="tiny",
        traffic=replace(LOCALE_B.traffic, warmup_s=30.0),
        rsu_lidar=replace(RSU_LIDAR, channels=16, azimuth_steps=256),
        cav_lidar=replace(CAV_LIDAR, channels=16, azimuth_steps=256),
    )


@pytest.fixture
def busy_traffic() -> TrafficConfig:
    return TrafficConfig(arrival_rate=0.12, cav_share=0.5, warmup_s=30.0)


@pytest.fixture(scope="session")
def scene():
    """A few frames of a coarse locale-b, untrained tiny perception and prediction models."""
    import torch

    from conductor.perception.grid import BevGrid
    from conductor.perception.model import PerceptionConfig, WorldFusion
    from conductor.prediction.data import lane_segments
    from conductor.prediction.model import MTRLite
    from conductor.prediction.predictor import LearnedPredictor

    cfg = replace(
        LOCALE_B,
        traffic=replace(LOCALE_B.traffic, warmup_s=30.0),
        rsu_lidar=replace(RSU_LIDAR, channels=16, azimuth_steps=256),
        cav_lidar=replace(CAV_LIDAR, channels=16, azimuth_steps=256),
    )
    sim = LocaleSimulator(cfg, 2)
    frames = list(sim.frames(0.4))
    torch.manual_seed(0)
    model = WorldFusion(PerceptionConfig(grid=BevGrid(half_extent=32.0, voxel=0.8))).eval()
    model.config = PerceptionConfig(
        grid=model.config.grid, score_threshold=0.0, max_detections=30
    )  # untrained: keep boxes to track
    messages = [
        [model.message(s.agent.agent_id, s.agent.kind, s.cloud, s.agent.pose)[0] for s in f.agents]
        for f in frames
    ]
    points = np.random.default_rng(0).uniform(-30, 30, (64, 2)).astype(np.float32)
    predictor = LearnedPredictor(MTRLite(points), lane_segments(sim.locale))
    return frames, messages, model, predictor
