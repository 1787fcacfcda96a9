"""The unit of work of every experiment: one policy on one scenario, one *cell*.

A :class:`Scenario` names a locale (a preset, a sweep locale or an explicit config),
a seed and a number of frames. Its frames are simulated and every cooperating
agent's message encoded once (:func:`encode_scenario`, cached on disk), then any
number of cells replay them through ``EdgePipeline`` with a policy, a fixed or
adaptive K_cav and a cost profile. Stage times are *modelled* from the profile at
each update's actual N, K_cav, M and fresh-prediction count, as the paper's offline
profiler does; the detection, tracking and prediction themselves are real. A cell
returns its per-update rows (and, on request, per-prediction errors against
ground truth), which the experiments aggregate.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from conductor.control.controller import ControllerConfig
from conductor.core.contracts import Frame
from conductor.edge.pipeline import StepResult
from conductor.edge.timer import Slowdown
from conductor.eval.edge_setup import build_pipeline, shipped_models, shipped_perception
from conductor.eval.experiments import scenario_cache
from conductor.eval.run_locale import UpdateRow, encode_locale, run_frames
from conductor.network.aoi import AoIModel
from conductor.network.conditions import network_model
from conductor.perception.encoded import EncodedFrame
from conductor.sim.config import SimConfig
from conductor.sim.presets import DEFAULT_WORLD, in_world, preset, sweep_locale, world_of

if TYPE_CHECKING:
    from conductor.perception.model import WorldFusion

HORIZONS_S = (1.0, 3.0, 5.0)
MOVING_MPS = 2.0


@dataclass(frozen=True)
class Scenario:
    """``name``: "locale-a", "locale-b" or "sweep-<i>" in ``world``; or any name with
    an explicit ``config`` (taken as it is)."""

    name: str
    seed: int
    frames: int
    config: SimConfig | None = None
    world: str = DEFAULT_WORLD
    # the contributors uplinking their own boxes and the edge refining the fused boxes by
    # them, by the rule named (WorldFusion.set_box_refine: on, add, off = the paper's)
    box_refine: str = "on"

    def sim_config(self) -> SimConfig:
        if self.config is not None:
            return self.config
        if self.name.startswith("sweep-"):
            return in_world(sweep_locale(int(self.name.split("-", 1)[1]), self.seed), self.world)
        return in_world(preset(self.name), self.world)

    @property
    def sim_seed(self) -> int:
        """Sweep locales run at ``seed * 1000 + index``, as ``conductor simulate`` does."""
        if self.config is None and self.name.startswith("sweep-"):
            return self.seed * 1000 + int(self.name.split("-", 1)[1])
        return self.seed

    @property
    def key(self) -> str:
        digest = hashlib.sha1(repr(self.sim_config()).encode()).hexdigest()[:10]
        return f"{self.name}-s{self.seed}-f{self.frames}-{digest}{self.refine_tag}"

    @property
    def refine_tag(self) -> str:
        """What a non-default refinement adds to the scenario's cache names and keys (the
        default adds nothing, so the encodings cached before the option stay valid)."""
        return "" if self.box_refine == "on" else f"-refine-{self.box_refine}"

    def perception(self, model: WorldFusion) -> WorldFusion:
        """``model`` (the shipped perception) as this scenario runs it: a view with its
        box refinement (``WorldFusion.with_options``)."""
        return model.with_options(box_refine=self.box_refine)


@dataclass(frozen=True)
class CellSpec:
    scenario: Scenario
    policy: str
    fixed_k: int | None = None
    profile: str = "paper-a10"
    deadline_ms: float = 130.0
    repeat: int = 0  # a different random stream (random selection, network draws)
    predictions: bool = False  # also score every forecast against ground truth
    controller: ControllerConfig | None = None  # replaces the policy's (its D included)
    network: str = "default"  # a named condition (conductor.network.conditions)
    slowdown: Slowdown | None = None  # a simulated co-tenant on the edge node


@dataclass(frozen=True)
class PredictionError:
    """One track's forecast at one update, scored at 1/3/5 s (NaN past the data)."""

    frame: int
    source: int
    moving: bool
    fde: tuple[float, ...]
    ade: tuple[float, ...]


@dataclass
class CellResult:
    spec: CellSpec
    rows: list[UpdateRow]
    predictions: list[PredictionError] = field(default_factory=list)


# ---------------------------------------------------------------------- encoding
def encode_scenario(scenario: Scenario, cache_dir: Path | None = None) -> list[EncodedFrame]:
    """Simulate and encode a scenario once with the shipped perception weights; with
    ``cache_dir``, reuse a previous run (``scenario_cache``: data only, keyed by the
    code version, the producing sources, the config and the weights)."""
    config = scenario.sim_config()
    key = scenario_cache.entry_key(
        f"{config!r}|{scenario.sim_seed}|{scenario.frames}{scenario.refine_tag}",
        world_of(config),
    )
    path = cache_dir / f"{scenario.key}.npz" if cache_dir is not None else None
    if path is not None and (cached := scenario_cache.load(path, key)) is not None:
        return cached
    from conductor.sim.simulator import LocaleSimulator

    # the encoder only (no predictor needed), uplinking boxes or not as the scenario says
    model = scenario.perception(shipped_perception(world_of(config)))
    sim = LocaleSimulator(config, scenario.sim_seed)
    frames = encode_locale(model, sim.frames(scenario.frames / sim.config.frame_rate))
    if path is not None:
        scenario_cache.save(path, key, frames)
    return frames


_LOGS: dict[str, object] = {}


def _future_log(scenario: Scenario, seconds: float):
    """Every vehicle's logged states over the scenario plus the forecast horizon."""
    key = f"{scenario.key}-{seconds:.1f}"
    if key not in _LOGS:
        from conductor.prediction.data import record_log

        if len(_LOGS) > 4:
            _LOGS.clear()
        _LOGS[key] = record_log(scenario.sim_config(), scenario.sim_seed, seconds)
    return _LOGS[key]


# ---------------------------------------------------------------------- one cell
def run_cell(
    spec: CellSpec,
    cache_dir: Path | None = None,
    frames: list[EncodedFrame] | None = None,
    aoi: AoIModel | None = None,
) -> CellResult:
    """Replay one scenario's encoded frames through one policy (modelled stage times)."""
    scenario = spec.scenario
    if frames is None:
        frames = encode_scenario(scenario, cache_dir)
    shipped, predictor = shipped_models(scenario.sim_config(), scenario.sim_seed)
    model = scenario.perception(shipped)  # the edge refines by the scenario's rule
    seed = scenario.seed * 7919 + spec.repeat
    pipe = build_pipeline(
        model,
        predictor,
        spec.policy,
        seed,
        spec.profile,
        spec.deadline_ms,
        timing="modelled",
        fixed_k=spec.fixed_k,
        controller=spec.controller,
        slowdown=spec.slowdown,
    )
    scorer: Callable[[StepResult, Frame], None] | None = None
    errors: list[PredictionError] = []
    if spec.predictions:
        cfg = scenario.sim_config()
        seconds = scenario.frames / cfg.frame_rate + max(HORIZONS_S) + 0.2
        log = _future_log(scenario, seconds)
        scorer = _prediction_scorer(log, errors)
    rows = run_frames(
        pipe,
        frames,
        aoi or network_model(spec.network),
        np.random.default_rng(seed + 1),
        on_result=scorer,
    )
    return CellResult(spec, rows, errors)


def _prediction_scorer(log, errors: list[PredictionError]):
    """Score each track's forecast against the matched vehicle's logged future."""
    col_of = {int(v): c for c, v in enumerate(log.ids)}
    n_log = log.states.shape[0]

    def score(result: StepResult, frame: Frame) -> None:
        world = result.world
        tracks, fc = world.tracks, world.forecast
        if len(tracks) == 0:
            return
        gt = frame.gt
        if len(gt.ids) == 0:
            return
        d = np.hypot(
            tracks.boxes[:, None, 0] - gt.boxes[None, :, 0],
            tracks.boxes[:, None, 1] - gt.boxes[None, :, 1],
        )
        nearest = d.argmin(axis=1)
        f0 = frame.index
        steps = fc.trajectories.shape[2]
        for r in range(len(tracks)):
            if d[r, nearest[r]] > 1.5:
                continue  # a false track: nothing to score against
            gid = int(gt.ids[nearest[r]])
            if gt.parked[nearest[r]]:
                future = np.repeat(gt.boxes[nearest[r], None, :2], steps, axis=0).astype(float)
                valid = np.ones(steps, bool)
            elif gid in col_of:
                c = col_of[gid]
                idx = f0 + 1 + np.arange(steps)
                inside = idx < n_log
                future = np.zeros((steps, 2))
                valid = np.zeros(steps, bool)
                future[inside] = log.states[idx[inside], c, :2]
                valid[inside] = log.valid[idx[inside], c]
            else:
                continue
            speed = float(np.hypot(*gt.velocities[nearest[r], :2]))
            modes = fc.trajectories[r]
            probs = fc.probabilities[r]
            use = modes[probs > 0] if (probs > 0).any() else modes[:1]
            disp = np.hypot(*(use - future[None]).transpose(2, 0, 1))  # (K, T)
            fde, ade = [], []
            for h in HORIZONS_S:
                k = int(round(h * 10))
                if k > steps or not valid[:k].all():
                    fde.append(float("nan"))
                    ade.append(float("nan"))
                    continue
                fde.append(float(disp[:, k - 1].min()))
                ade.append(float(disp[:, :k].mean(axis=1).min()))
            errors.append(
                PredictionError(
                    frame.index, int(fc.source[r]), speed >= MOVING_MPS, tuple(fde), tuple(ade)
                )
            )

    return score
