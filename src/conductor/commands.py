"""Implementations of the CLI commands (argument parsing lives in ``cli``)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from conductor.core.clock import WallClock
from conductor.core.config import load_toml
from conductor.core.errors import ConductorError, ConfigError
from conductor.sim.config import SimConfig
from conductor.sim.presets import DEFAULT_SWEEP_LOCALES, preset, sweep_locale
from conductor.sim.recording import Recording, RecordingWriter
from conductor.sim.simulator import LocaleSimulator
from conductor.sim.stats import RunStats

console = Console()
err_console = Console(stderr=True)

# The paper's figures for each preset (Methodology §Dataset), shown beside ours.
PAPER_TARGETS: dict[str, dict[str, str]] = {
    "locale-a": {"n_mean": "≈23", "rsu_occlusion_pct": "5–15 (paper 9)"},
    "locale-b": {"n_mean": "≈12", "rsu_occlusion_pct": "35–55 (paper 45)"},
    "sweep": {"n_mean": "≈11.3", "n_median": "≈10", "n_p95": "≈21", "n_max": "≤33"},
}
_LABELS = {
    "frames": "frames",
    "n_mean": "cooperating agents N, mean",
    "n_median": "N, median",
    "n_p95": "N, p95",
    "n_min": "N, min",
    "n_max": "N, max",
    "objects_in_locale_mean": "objects in locale, mean",
    "rsu_occlusion_pct": "RSU occlusion % (line of sight)",
    "rsu_occlusion_points_pct": "RSU occlusion % (point count)",
    "points_per_agent_mean": "points per scanned agent, mean",
    "seconds_per_frame_mean": "simulation s/frame, mean",
    "seconds_per_frame_max": "simulation s/frame, max",
}


def apply_overrides(config: SimConfig, path: Path) -> SimConfig:
    """The preset ``config`` with the fields of a TOML file replaced."""
    return load_toml(SimConfig, path, base=config)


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
            raise ConfigError("--locales only applies to --preset sweep")
        runs = [_Run(preset(args.preset), args.seed, args.out)]
    if args.config:
        runs = [_Run(apply_overrides(r.config, args.config), r.seed, r.out) for r in runs]
    return runs


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err_console,
        transient=True,
    )


def run_simulation(
    runs: list[_Run], seconds: float, lidar: str, progress_label: str = "simulating"
) -> tuple[RunStats, list[dict[str, Any]]]:
    """Simulate (and record) every run; returns pooled stats and per-run summaries."""
    clock = WallClock()
    pooled = RunStats()
    per_run = []
    frames_per_run = int(round(seconds * runs[0].config.frame_rate)) if runs else 0
    with _progress() as bar:
        task = bar.add_task(progress_label, total=frames_per_run * len(runs))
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


def print_stats_table(title: str, summary: dict[str, float], targets: dict[str, str]) -> None:
    table = Table(title=title)
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_column("paper / target", justify="right")
    for key, label in _LABELS.items():
        if key not in summary:
            continue
        value = summary[key]
        text = f"{int(value)}" if key == "frames" else f"{value:.2f}"
        table.add_row(label, text, targets.get(key, ""))
    console.print(table)


def simulate(args: argparse.Namespace) -> int:
    if args.lidar not in ("all", "rsu"):
        raise ConfigError(f"--lidar must be 'all' or 'rsu', got {args.lidar!r}")
    if not (args.stats or args.out or args.json):
        raise ConfigError("nothing to do: give --stats, --json FILE and/or --out DIR")
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise ConfigError(f"--out {args.out} exists and is not a folder")
    runs = _runs(args)
    if round(args.seconds * runs[0].config.frame_rate) < 1:
        raise ConfigError(f"--seconds {args.seconds} gives no frame; simulate at least 0.1 s")
    stats, per_run = run_simulation(runs, args.seconds, args.lidar)
    summary = stats.summary()
    if args.stats or args.json:
        title = f"simulate --preset {args.preset} --seconds {args.seconds:g} --seed {args.seed}"
        print_stats_table(title, summary, PAPER_TARGETS.get(args.preset, {}))
        if len(per_run) > 1:
            _print_per_locale(per_run)
    if args.json:
        from conductor.cli import write_json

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


def _print_per_locale(per_run: list[dict[str, Any]]) -> None:
    table = Table(title="per locale")
    for col in ("locale", "frames", "N mean", "N max", "occlusion %"):
        table.add_column(col, justify="right")
    for row in per_run:
        table.add_row(
            row["name"],
            str(int(row["frames"])),
            f"{row['n_mean']:.1f}",
            str(int(row["n_max"])),
            f"{row['rsu_occlusion_pct']:.1f}",
        )
    console.print(table)


def view(args: argparse.Namespace) -> int:
    from conductor.sim.bev_view import render_bev

    recording = Recording(args.folder)
    frame = recording.frame(args.frame)
    path = render_bev(frame, recording.locale, args.out, extent=args.extent)
    console.print(f"wrote {path}")
    return 0


def demo(args: argparse.Namespace) -> int:
    """Until the edge pipeline lands: simulate locale-b, print stats, draw a frame."""
    from conductor.cli import write_json
    from conductor.sim.bev_view import render_bev

    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConductorError(f"cannot create {out}: {exc.strerror}") from exc
    run = _Run(preset("locale-b"), args.seed, out / "recording")
    if (out / "recording" / "index.jsonl").exists():
        import shutil

        shutil.rmtree(out / "recording")
    stats, _ = run_simulation([run], args.seconds, "all", "simulating locale-b")
    summary = stats.summary()
    print_stats_table(
        f"demo: locale-b, {args.seconds:g} s, seed {args.seed}", summary, PAPER_TARGETS["locale-b"]
    )
    recording = Recording(out / "recording")
    picture = render_bev(recording.frame(len(recording) - 1), recording.locale, out / "bev.png")
    write_json(out / "stats.json", {"command": "demo", "preset": "locale-b", "summary": summary})
    console.print(f"wrote {picture}, {out / 'stats.json'} and the recording in {out / 'recording'}")
    return 0
