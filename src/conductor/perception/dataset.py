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
from conductor.sim.config import SimConfig
from conductor.sim.presets import preset, sweep_locale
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


def training_runs(scale: float = 1.0) -> list[RunSpec]:
    """The training split; ``scale`` stretches every run's duration."""
    runs = [RunSpec(f"locale-a-s{s}", preset("locale-a"), s, 6.0 * scale) for s in range(1, 5)]
    runs += [RunSpec(f"locale-b-s{s}", preset("locale-b"), s, 6.0 * scale) for s in range(1, 7)]
    runs += [RunSpec(f"sweep-{i:03d}", sweep_locale(i), 1000 + i, 3.0 * scale) for i in range(16)]
    return runs


def validation_runs(preset_name: str, seeds: tuple[int, ...], seconds: float) -> list[RunSpec]:
    if preset_name == "sweep":
        return [RunSpec(f"sweep-{i:03d}", sweep_locale(i), 1000 + i, seconds) for i in seeds]
    return [RunSpec(f"{preset_name}-s{s}", preset(preset_name), s, seconds) for s in seeds]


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
