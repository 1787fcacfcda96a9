"""Building the edge a run needs: the shipped models and one configured pipeline.

``demo``, ``run``, ``profile`` and every ``reproduce`` cell build their edge here, so a
policy means the same pipeline everywhere; the ground-truth oracle selector is
injected here (the edge never builds it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from functools import lru_cache

import numpy as np

from conductor.control.controller import PAPER_ALGORITHM_1, ControllerConfig
from conductor.control.cost_model import CostProfile
from conductor.control.cost_model import profile as load_profile
from conductor.control.policy import PolicyConfig
from conductor.control.policy import policy as policy_of
from conductor.edge.admission import AdmissionConfig
from conductor.edge.pipeline import EdgePipeline
from conductor.edge.pose_check import PoseCheckConfig
from conductor.edge.timer import Slowdown, Timing
from conductor.eval.oracle import OracleSelector
from conductor.perception.model import WorldFusion, weights_for
from conductor.prediction.predictor import LearnedPredictor
from conductor.sim.config import SimConfig
from conductor.sim.presets import DEFAULT_WORLD, world_of

_PREDICTORS: dict[str, LearnedPredictor] = {}


@lru_cache(maxsize=2)
def shipped_perception(world: str = DEFAULT_WORLD) -> WorldFusion:
    """The shipped perception weights of ``world``, loaded and warmed up."""
    model = WorldFusion.load(weights_for(world))
    model.warm_up()
    return model


def shipped_models(config: SimConfig, seed: int) -> tuple[WorldFusion, LearnedPredictor]:
    """The shipped perception model and a predictor with the locale's lanes (memoized)."""
    from conductor.prediction.data import lane_segments
    from conductor.sim.simulator import LocaleSimulator

    key = f"{config!r}-{seed}"
    if key not in _PREDICTORS:
        locale = LocaleSimulator(config, seed, lidar="rsu").locale
        predictor = LearnedPredictor.load(lane_segments(locale))
        predictor.warm_up()
        if len(_PREDICTORS) > 8:
            _PREDICTORS.clear()
        _PREDICTORS[key] = predictor
    return shipped_perception(world_of(config)), _PREDICTORS[key]


def controller_config(pol: PolicyConfig, deadline_ms: float) -> ControllerConfig:
    """The policy's controller: the project's (union M̂, joint utility) or Algorithm 1."""
    if pol.controller == "paper":
        return replace(PAPER_ALGORITHM_1, deadline_ms=deadline_ms)
    return ControllerConfig(deadline_ms=deadline_ms)


def build_pipeline(
    model: WorldFusion,
    predictor: LearnedPredictor | None,
    policy_name: str,
    seed: int,
    profile: str = "paper-a10",
    deadline_ms: float = 130.0,
    timing: Timing = "measured",
    fixed_k: int | None = None,
    controller: ControllerConfig | None = None,
    slowdown: Slowdown | None = None,
    pose_check: bool = False,
) -> EdgePipeline:
    """One edge service running ``policy_name``; the oracle policy gets its selector.
    ``controller`` replaces the policy's controller configuration (and its deadline);
    ``pose_check``: check the fused CAVs' claimed poses against the RSU's map."""
    pol = policy_of(policy_name, fixed_k)
    oracle = OracleSelector(model.config.grid.half_extent) if pol.selector == "oracle" else None
    return EdgePipeline(
        model,
        predictor,
        load_profile(profile),
        pol,
        controller or controller_config(pol, deadline_ms),
        rng=np.random.default_rng(seed),
        selector=oracle,
        timing=timing,
        slowdown=slowdown,
        admission_config=AdmissionConfig(pose_check=PoseCheckConfig() if pose_check else None),
    )


def profile_locale(
    config: SimConfig, seed: int, frames: int, on_step: Callable[[str], None] | None = None
) -> CostProfile:
    """Fit eq. 1 on this machine from ``frames`` frames of a locale (shipped models)."""
    from conductor.edge.profiler import profile_stages
    from conductor.sim.simulator import LocaleSimulator

    model, predictor = shipped_models(config, seed)
    sim_frames = list(LocaleSimulator(config, seed).frames(frames / config.frame_rate))
    return profile_stages(model, predictor, sim_frames, on_step=on_step)
