"""Shared fixtures: tiny simulator configs that run in well under a second."""

from __future__ import annotations

from dataclasses import replace

import pytest

from conductor.sim.config import CAV_LIDAR, RSU_LIDAR, SimConfig, TrafficConfig
from conductor.sim.presets import LOCALE_B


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
