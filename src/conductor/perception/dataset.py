"""Simulator data for perception: which locales and seeds train, which validate.

Training uses traffic seeds 1–49 of the study locales and sweep locales 0–31;
locale-b seeds 50–51 choose the fusion's confidence weight after training
(``perception.calibration``); validation uses traffic seeds ≥ 100 (held-out seeds)
and sweep locales ≥ 100 (held-out geometries). Frames are recorded in the simulator's own format
(docs/data-format.md) under one folder per run.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from conductor.core.contracts import Frame
from conductor.core.errors import ConfigError
from conductor.sim.config import SimConfig
from conductor.sim.presets import in_world, preset, sweep_locale
from conductor.sim.recording import Recording, RecordingWriter
from conductor.sim.simulator import LocaleSimulator

HELD_OUT_SEEDS = (100, 101, 102)
HELD_OUT_SWEEP = (100, 101)


@dataclass(frozen=True)
class RunSpec:
    name: str
    config: SimConfig
    seed: int
    seconds: float


FIRST_HELD_OUT_SWEEP = 100  # sweep geometries from here on are never trained on


def training_runs(
    scale: float = 1.0, world: str = "ideal", sweep_locales: int = 16
) -> list[RunSpec]:
    """The training split; ``scale`` stretches every run's duration; ``world``: the
    simulator's world (``presets.in_world``; the realistic one records under its own
    names, so the two never share a frame store); ``sweep_locales``: how many sweep
    geometries (0 .. n-1, all below the held-out ones)."""
    if not 0 <= sweep_locales <= FIRST_HELD_OUT_SWEEP:
        raise ConfigError(
            f"sweep_locales must be in [0, {FIRST_HELD_OUT_SWEEP}], got {sweep_locales}"
        )
    tag = "" if world == "ideal" else f"{world}-"

    def w(config: SimConfig) -> SimConfig:
        return in_world(config, world)

    runs = [
        RunSpec(f"{tag}locale-a-s{s}", w(preset("locale-a")), s, 6.0 * scale) for s in range(1, 5)
    ]
    runs += [
        RunSpec(f"{tag}locale-b-s{s}", w(preset("locale-b")), s, 6.0 * scale) for s in range(1, 7)
    ]
    runs += [
        RunSpec(f"{tag}sweep-{i:03d}", w(sweep_locale(i)), 1000 + i, 3.0 * scale)
        for i in range(sweep_locales)
    ]
    return runs


def validation_runs(
    preset_name: str, seeds: tuple[int, ...], seconds: float, world: str = "ideal"
) -> list[RunSpec]:
    if preset_name == "sweep":
        return [
            RunSpec(f"sweep-{i:03d}", in_world(sweep_locale(i), world), 1000 + i, seconds)
            for i in seeds
        ]
    config = in_world(preset(preset_name), world)
    return [RunSpec(f"{preset_name}-s{s}", config, s, seconds) for s in seeds]


def simulated_frames(runs: list[RunSpec]) -> tuple[int, Iterator[Frame]]:
    """The frame count of ``runs`` and a generator simulating them one after another."""
    total = sum(int(round(r.seconds * r.config.frame_rate)) for r in runs)

    def frames() -> Iterator[Frame]:
        for run in runs:
            yield from LocaleSimulator(run.config, run.seed).frames(run.seconds)

    return total, frames()


def record_runs(
    runs: list[RunSpec], root: Path, on_frame: Callable[[], None] | None = None
) -> None:
    """Record each run under ``root/<name>`` unless it is already there."""
    for run in runs:
        folder = root / run.name
        if (folder / "index.jsonl").exists():
            continue
        sim = LocaleSimulator(run.config, run.seed)
        writer = RecordingWriter(folder, run.config, run.seed, sim.locale)
        for frame in sim.frames(run.seconds):
            writer.write(frame)
            if on_frame:
                on_frame()


class FramePool:
    """Random access to every frame of several recordings."""

    def __init__(self, folders: list[Path]) -> None:
        self.recordings = [Recording(f) for f in folders]
        self.index = [(r, i) for r, rec in enumerate(self.recordings) for i in range(len(rec))]

    def __len__(self) -> int:
        return len(self.index)

    def __call__(self, k: int) -> Frame:
        r, i = self.index[k]
        return self.recordings[r].frame(i)
