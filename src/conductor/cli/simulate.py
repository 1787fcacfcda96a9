"""``conductor simulate``: simulate a locale; print its statistics and/or record it."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from conductor.cli.options import (
    PRESETS,
    add_config,
    add_json,
    non_negative,
    positive_int,
    seed_value,
)
from conductor.cli.output import CliError, console, err_console, figure_table, progress, write_json
from conductor.core.clock import WallClock
from conductor.core.config import load_toml
from conductor.sim.config import SimConfig
from conductor.sim.presets import DEFAULT_SWEEP_LOCALES, in_world, preset, sweep_locale
from conductor.sim.recording import RecordingWriter
from conductor.sim.simulator import LocaleSimulator
from conductor.sim.stats import RunStats

# The paper's figures for each preset (Methodology §Dataset), shown beside ours.
PAPER_TARGETS: dict[str, dict[str, str]] = {
    "locale-a": {"n_mean": "≈23", "rsu_occlusion_pct": "5–15 (paper 9)"},
    "locale-b": {"n_mean": "≈12", "rsu_occlusion_pct": "35–55 (paper 45)"},
    "sweep": {"n_mean": "≈11.3", "n_median": "≈10", "n_p95": "≈21", "n_max": "≤33"},
}
LABELS = {
    "frames": "frames",
    "n_mean": "cooperating agents N, mean",
    "n_median": "N, median",
    "n_p95": "N, p95",
    "n_min": "N, min",
    "n_max": "N, max",
    "objects_in_locale_mean": "objects in locale, mean",
    "rsu_occlusion_pct": "RSU occlusion % (line of sight)",
    "rsu_occlusion_points_pct": "RSU occlusion % (point count)",
    "rsu_occluded_seen_pct": "line-of-sight occluded with RSU returns, %",
    "points_per_agent_mean": "points per scanned agent, mean",
    "seconds_per_frame_mean": "simulation s/frame, mean",
    "seconds_per_frame_max": "simulation s/frame, max",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="simulate a locale; print stats and/or record frames")
    p.add_argument("--preset", choices=PRESETS, default="locale-a", help="study locale or sweep")
    p.add_argument("--seconds", type=non_negative, default=3.0, help="scene seconds to simulate")
    p.add_argument("--seed", type=seed_value, default=0, help="traffic seed")
    p.add_argument("--out", type=Path, help="record frames to this folder")
    p.add_argument("--stats", action="store_true", help="print connectivity/occlusion stats")
    add_json(p)
    p.add_argument("--locales", type=positive_int, help="sweep: locale count (default 32)")
    p.add_argument(
        "--lidar",
        choices=("all", "rsu"),
        default="all",
        help="'all' scans every cooperating agent; 'rsu' only the RSU (faster stats)",
    )
    add_config(p)
    p.set_defaults(handler=simulate)


def apply_overrides(config: SimConfig, path: Path | None, world: str = "ideal") -> SimConfig:
    """The preset ``config`` in ``world``, with the fields of a TOML file replaced
    (``path`` None: none)."""
    config = in_world(config, world)
    return config if path is None else load_toml(SimConfig, path, base=config)


@dataclass(frozen=True)
class _Run:
    config: SimConfig
    seed: int
    out: Path | None


def _runs(args: argparse.Namespace) -> list[_Run]:
    if args.preset == "sweep":
        count = args.locales or DEFAULT_SWEEP_LOCALES
        runs = []
        for i in range(count):
            cfg = sweep_locale(i, args.seed)
            out = args.out / cfg.name if args.out else None
            runs.append(_Run(cfg, args.seed * 1000 + i, out))
    else:
        if args.locales is not None:
            raise CliError("--locales only applies to --preset sweep")
        runs = [_Run(preset(args.preset), args.seed, args.out)]
    return [_Run(apply_overrides(r.config, args.config, args.world), r.seed, r.out) for r in runs]


def run_simulation(runs: list[_Run], seconds: float, lidar: str) -> tuple[RunStats, list[dict]]:
    """Simulate (and record) every run; returns pooled stats and per-run summaries."""
    clock = WallClock()
    pooled = RunStats()
    per_run = []
    frames_per_run = int(round(seconds * runs[0].config.frame_rate)) if runs else 0
    with progress() as bar:
        task = bar.add_task("simulating", total=frames_per_run * len(runs))
        for run in runs:
            sim = LocaleSimulator(run.config, run.seed, lidar=lidar)  # type: ignore[arg-type]
            writer = RecordingWriter(run.out, run.config, run.seed, sim.locale) if run.out else None
            stats = RunStats()
            frames = sim.frames(seconds)
            while True:
                start = clock.now()
                frame = next(frames, None)
                if frame is None:
                    break
                stats.add(frame, clock.now() - start)
                if writer:
                    writer.write(frame)
                bar.advance(task)
            if stats.frames:
                per_run.append({"name": run.config.name, "seed": run.seed, **stats.summary()})
            pooled.extend(stats)
    return pooled, per_run


def simulate(args: argparse.Namespace) -> int:
    if not (args.stats or args.out or args.json):
        raise CliError("nothing to do: give --stats, --json FILE and/or --out DIR")
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise CliError(f"--out {args.out} exists and is not a folder")
    runs = _runs(args)
    if round(args.seconds * runs[0].config.frame_rate) < 1:
        raise CliError(f"--seconds {args.seconds} gives no frame; simulate at least 0.1 s")
    stats, per_run = run_simulation(runs, args.seconds, args.lidar)
    summary = stats.summary()
    if args.stats or args.json:
        title = f"simulate --preset {args.preset} --seconds {args.seconds:g} --seed {args.seed}"
        _print_stats(title, summary, PAPER_TARGETS.get(args.preset, {}))
        if len(per_run) > 1:
            _print_per_locale(per_run)
    if args.json:
        write_json(
            args.json,
            {
                "command": "simulate",
                "preset": args.preset,
                "seed": args.seed,
                "seconds": args.seconds,
                "lidar": args.lidar,
                "summary": summary,
                "locales": per_run,
            },
        )
    if args.out:
        err_console.print(f"recorded {stats.frames} frames to {args.out}")
    return 0


def _print_stats(title: str, summary: dict[str, float], targets: dict[str, str]) -> None:
    rows = [
        [
            label,
            f"{int(summary[key])}" if key == "frames" else f"{summary[key]:.2f}",
            targets.get(key, ""),
        ]
        for key, label in LABELS.items()
        if key in summary
    ]
    console.print(figure_table(title, ["figure", "value", "paper / target"], rows))


def _print_per_locale(per_run: list[dict[str, Any]]) -> None:
    rows = [
        [
            row["name"],
            str(int(row["frames"])),
            f"{row['n_mean']:.1f}",
            str(int(row["n_max"])),
            f"{row['rsu_occlusion_pct']:.1f}",
        ]
        for row in per_run
    ]
    cols = ["locale", "frames", "N mean", "N max", "occlusion %"]
    console.print(figure_table("per locale", cols, rows))
