"""Implementations of the CLI commands (argument parsing lives in ``cli``)."""

from __future__ import annotations

import argparse
import gc
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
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

# Wide enough for every table when output goes to a file or a pipe (no terminal width).
console = Console(width=None if sys.stdout.isatty() else 160)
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
    "rsu_occluded_seen_pct": "line-of-sight occluded with RSU returns, %",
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
    """The main job: locale-b with the shipped weights, Static-all and Joint side by side."""
    import torch

    from conductor.cli import write_json
    from conductor.control.controller import ControllerConfig
    from conductor.control.cost_model import PAPER_A10
    from conductor.control.policy import policy as policy_of
    from conductor.edge import wire
    from conductor.edge.pipeline import EdgePipeline
    from conductor.eval.encoded import encode_frames
    from conductor.eval.run_locale import run_frames, summarize, write_log
    from conductor.network.aoi import AoIModel
    from conductor.sim.bev_view import render_bev

    torch.set_num_threads(2)
    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConductorError(f"cannot create {out}: {exc.strerror}") from exc
    cfg = preset("locale-b")
    model, predictor = _edge_models(cfg, args.seed)
    summaries: dict[str, dict] = {}
    captured: dict[str, tuple] = {}
    n_frames = int(round(args.seconds * cfg.frame_rate))
    for name in ("static-all", "joint"):
        pipe = EdgePipeline(
            model,
            predictor,
            PAPER_A10,
            policy_of(name),
            ControllerConfig(),
            rng=np.random.default_rng(args.seed),
        )
        sim = LocaleSimulator(cfg, args.seed)
        with _progress() as bar:
            task = bar.add_task(f"demo: {name} on locale-b", total=n_frames)
            rows = run_frames(
                pipe,
                encode_frames(model, sim.frames(args.seconds)),
                AoIModel(),
                np.random.default_rng(args.seed + 1),
                on_update=lambda _row, bar=bar, task=task: bar.advance(task),
                on_result=lambda result, frame, name=name, sim=sim: captured.__setitem__(
                    name, (result, frame, sim.locale)
                ),
            )
        write_log(rows, out / f"{name}.csv")
        summaries[name] = summarize(rows, ControllerConfig().deadline_ms)
    _print_runs(
        f"demo: locale-b, {args.seconds:g} s, seed {args.seed}, profile paper-a10, "
        "D = 130 ms (edge times measured on this machine)",
        summaries,
    )
    result, frame, locale = captured["joint"]
    back = wire.deserialize(result.payload).world  # as a vehicle reads it
    picture = render_bev(
        frame,
        locale,
        out / "bev.png",
        tracks=back.tracks,
        forecast=back.forecast,
        title=f"Joint world model, locale-b t={frame.t:.1f}s: {len(back.tracks)} tracks, "
        f"K*_cav={back.k_cav} of {len(frame.agents) - 1} CAVs",
    )
    write_json(
        out / "summary.json",
        {"command": "demo", "preset": "locale-b", "seconds": args.seconds, "policies": summaries},
    )
    console.print(f"wrote {picture}, per-update logs and {out / 'summary.json'}")
    return 0


def train(args: argparse.Namespace) -> int:
    """``conductor train perception``: record the training split, train, calibrate β."""
    if args.what == "prediction":
        return train_prediction(args)
    if args.what != "perception":
        raise ConfigError(f"cannot train {args.what!r}; choose: perception, prediction")
    import json as _json

    import torch

    from conductor.perception.dataset import FramePool, record_runs, training_runs
    from conductor.perception.model import DEFAULT_WEIGHTS, WorldFusion
    from conductor.perception.training import TrainConfig
    from conductor.perception.training import train as run_training

    torch.set_num_threads(args.threads)
    out = args.out or DEFAULT_WEIGHTS
    if args.calibrate_only:
        model = WorldFusion.load(out)
        meta = dict(model.meta)
        meta["fusion_calibration"] = _calibrate_fusion(model)
        model.save(out, meta)
        sidecar = out.with_suffix(".json")
        extra = _json.loads(sidecar.read_text()) if sidecar.exists() else {}
        sidecar.write_text(_json.dumps({**extra, **meta}, indent=2))
        return 0
    data = args.data / "train"
    runs = training_runs(args.data_scale)
    total = sum(int(round(r.seconds * r.config.frame_rate)) for r in runs)
    with _progress() as bar:
        task = bar.add_task("recording training frames", total=total)
        record_runs(runs, data, on_frame=lambda: bar.advance(task))
    pool = FramePool([data / r.name for r in runs])
    model = WorldFusion()
    cfg = TrainConfig(minutes=args.minutes, max_steps=args.steps, seed=args.seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "frames": len(pool),
        "runs": [r.name for r in runs],
        "minutes": args.minutes,
        "torch_threads": args.threads,
        "yaw_aug_share": cfg.yaw_aug_share,
    }

    def checkpoint(step: int) -> None:
        model.save(out, {**meta, "steps": step})

    with _progress() as bar:
        task = bar.add_task("training", total=None)

        def progress(step: int, loss: float) -> None:
            bar.update(task, completed=step, description=f"training loss {loss:.3f}")

        losses = run_training(model, pool, len(pool), cfg, progress, checkpoint)
    meta["steps"] = len(losses)
    meta["fusion_calibration"] = _calibrate_fusion(model)
    model.save(out, meta)
    summary = _report_training("train perception", losses, out, args.json, frames=len(pool))
    (out.with_suffix(".json")).write_text(_json.dumps({**meta, **summary}, indent=2))
    return 0


def _simulated_frames(runs) -> tuple[int, Any]:
    """The frame count of ``runs`` and a generator simulating them one after another."""
    total = sum(int(round(r.seconds * r.config.frame_rate)) for r in runs)

    def frames():
        for run in runs:
            yield from LocaleSimulator(run.config, run.seed).frames(run.seconds)

    return total, frames()


def _calibrate_fusion(model) -> dict:
    """Choose the fusion's confidence weight β on the calibration seeds; print the table."""
    from conductor.perception.calibration import CALIBRATION_SEEDS, calibrate_confidence_weight
    from conductor.perception.dataset import validation_runs

    total, frames = _simulated_frames(validation_runs("locale-b", CALIBRATION_SEEDS, 3.0))
    with _progress() as bar:
        task = bar.add_task("calibrating the fusion's confidence weight", total=total)
        cal = calibrate_confidence_weight(model, frames, on_frame=lambda: bar.advance(task))
    table = Table(title=f"fusion confidence weight β (locale-b seeds {CALIBRATION_SEEDS})")
    table.add_column("β", justify="right")
    table.add_column("AP@0.5, RSU + all CAVs", justify="right")
    for beta, ap in cal.ap50.items():
        mark = " (learned)" if abs(beta - round(cal.learned, 4)) < 1e-9 else ""
        mark += " ← chosen" if beta == cal.chosen else ""
        table.add_row(f"{beta:g}{mark}", f"{ap:.3f}")
    console.print(table)
    return {
        "chosen": cal.chosen,
        "learned": cal.learned,
        "ap50": {f"{b:g}": ap for b, ap in cal.ap50.items()},
        "frames": cal.frames,
        "seeds": list(CALIBRATION_SEEDS),
    }


def _report_training(
    command: str, losses: list[float], out: Path, json_path: Path | None, **extra: int
) -> dict:
    """Print and (with --json) write the outcome of a training run."""
    summary = {"steps": len(losses), **extra, "final_loss": float(np.mean(losses[-100:]))}
    where = f" on {extra['frames']} frames" if "frames" in extra else ""
    console.print(
        f"trained {summary['steps']} steps{where}, final loss {summary['final_loss']:.3f}; "
        f"weights in {out}"
    )
    if json_path:
        from conductor.cli import write_json

        curve = losses[:: max(1, len(losses) // 200)]
        write_json(json_path, {"command": command, **summary, "loss_curve": curve})
    return summary


def _seed_list(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise ConfigError(f"--seeds must be integers separated by commas, got {text!r}") from None
    if not seeds:
        raise ConfigError("--seeds is empty")
    return seeds


def evaluate(args: argparse.Namespace) -> int:
    """``conductor eval detection`` and ``conductor eval tracking``."""
    if args.what == "tracking":
        return evaluate_tracking(args)
    if args.what == "prediction":
        return evaluate_prediction(args)
    if args.what != "detection":
        raise ConfigError(f"cannot evaluate {args.what!r}; choose: detection, tracking, prediction")
    import torch

    from conductor.eval.detection_eval import EvalConfig, evaluate_detection
    from conductor.perception.dataset import HELD_OUT_SEEDS, validation_runs
    from conductor.perception.model import DEFAULT_WEIGHTS, WorldFusion

    torch.set_num_threads(args.threads)
    seeds = _seed_list(args.seeds) if args.seeds else HELD_OUT_SEEDS
    model = WorldFusion.load(args.weights or DEFAULT_WEIGHTS)
    total, frames = _simulated_frames(validation_runs(args.preset, seeds, args.seconds))
    with _progress() as bar:
        task = bar.add_task("evaluating detection", total=total)
        result = evaluate_detection(
            model,
            frames,
            EvalConfig(random_k=args.k, seed=args.seed, matched_precision=args.precision),
            lambda: bar.advance(task),
        )
    table = Table(
        title=f"eval detection --preset {args.preset} --seeds {','.join(map(str, seeds))}"
        f" ({result['frames']} frames, global ranking)"
    )
    for col in (
        "setting",
        "AP@0.3",
        "AP@0.5",
        "AP@0.7",
        "recall@1.5m",
        "precision@1.5m",
        "RSU-occluded recall",
        "RSU-hidden recall",
        f"recall @P≥{args.precision:g}",
        f"RSU-occluded @P≥{args.precision:g}",
        f"RSU-hidden @P≥{args.precision:g}",
    ):
        table.add_column(col, justify="right")
    for name, m in result["settings"].items():  # type: ignore[union-attr]
        table.add_row(
            name,
            *(
                f"{m[k]:.3f}"
                for k in (
                    "ap@0.3",
                    "ap@0.5",
                    "ap@0.7",
                    "recall",
                    "precision",
                    "rsu_occluded_recall",
                    "rsu_hidden_recall",
                    "recall_at_precision",
                    "rsu_occluded_recall_at_precision",
                    "rsu_hidden_recall_at_precision",
                )
            ),
        )
    console.print(table)
    gain = Table(title="RSU-occluded recall, RSU + all CAVs over RSU only")
    for col in ("flag", "operating point", "RSU only", "RSU + all", "ratio", "largest possible"):
        gain.add_column(col, justify="right")
    for row in result["occlusion_gain"]:  # type: ignore[union-attr]
        gain.add_row(
            row["flag"],
            row["operating_point"]
            if row["operating_point"] != "matched precision"
            else f"P≥{args.precision:g}",
            f"{row['rsu-only']:.3f}",
            f"{row['rsu+all']:.3f}",
            "unbounded" if row["ratio"] is None else f"{row['ratio']:.2f}×",
            "unbounded" if row["ceiling"] is None else f"{row['ceiling']:.2f}×",
        )
    console.print(gain)
    sizes = result["message_bytes"]
    console.print(
        f"message bytes: p50 {sizes['p50']:.0f}, p95 {sizes['p95']:.0f}, "  # type: ignore[index]
        f"max {sizes['max']:.0f}"
    )  # type: ignore[index]
    if args.json:
        from conductor.cli import write_json

        write_json(
            args.json,
            {"command": "eval detection", "preset": args.preset, "seeds": list(seeds), **result},
        )
    return 0


def evaluate_tracking(args: argparse.Namespace) -> int:
    """``conductor eval tracking``: MOTA / ID switches per sequence on noisy ground truth."""
    from conductor.eval.tracking_eval import DetectionNoise, evaluate_sequence

    preset_name = args.preset
    seeds = _seed_list(args.seeds) if args.seeds else (100, 101, 102)
    seconds = args.seconds
    noise = DetectionNoise()
    rows = []
    with _progress() as bar:
        frames_per = int(round(seconds * 10))
        task = bar.add_task("evaluating tracking", total=frames_per * len(seeds))
        for seed in seeds:
            sim = LocaleSimulator(preset(preset_name), seed, lidar="rsu")
            result = evaluate_sequence(
                sim.frames(seconds), noise, seed, on_frame=lambda: bar.advance(task)
            )
            rows.append({"sequence": f"{preset_name}-s{seed}", **result})
    table = Table(
        title=f"eval tracking --preset {preset_name} (noise: pos 0.2 m, yaw 3 deg, "
        "10% missed, 1 false positive/frame; 2 m gate)"
    )
    for col in (
        "sequence",
        "frames",
        "MOTA",
        "MOTP (m)",
        "ID switches",
        "IDF1",
        "tracks",
        "update ms",
    ):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(
            r["sequence"],
            f"{r['frames']:.0f}",
            f"{r['mota']:.3f}",
            f"{r['motp']:.3f}",
            f"{r['id_switches']:.0f}",
            f"{r['idf1']:.3f}",
            f"{r['tracks_mean']:.1f}",
            f"{r['update_ms_mean']:.2f}",
        )
    console.print(table)
    if args.json:
        from conductor.cli import write_json

        write_json(
            args.json, {"command": "eval tracking", "preset": preset_name, "sequences": rows}
        )
    return 0


def network(args: argparse.Namespace) -> int:
    """``conductor network table`` and ``conductor network calibrate``."""
    from conductor.network.delay_table import format_table, load_table, packaged_table

    if args.action == "table":
        uplink = load_table(args.table) if args.table else packaged_table("uplink_default")
        unicast = packaged_table("downlink_unicast")
        for title, table in (("uplink", uplink), ("downlink unicast (counterfactual)", unicast)):
            t = Table(title=f"{title}: {table.source}")
            for col in ("N", "payload B", "mean ms", "p95 ms", "PRR"):
                t.add_column(col, justify="right")
            for i, n in enumerate(table.n):
                for j, p in enumerate(table.payload):
                    t.add_row(
                        f"{n:g}",
                        f"{p:g}",
                        f"{table.mean[i, j]:.2f}",
                        f"{table.p95[i, j]:.2f}",
                        f"{table.prr[i, j]:.3f}",
                    )
            console.print(t)
            console.print(table.provenance, style="dim")
        console.print(
            "downlink multicast (NR-MBS, analytical): 9 ms mean, 10.5 ms p95 for any "
            "number of recipients; pessimistic variants 20 and 40 ms",
            style="dim",
        )
        if args.json:
            from conductor.cli import write_json

            write_json(
                args.json,
                {
                    "command": "network table",
                    "uplink": {"source": uplink.source, "csv": format_table(uplink)},
                    "downlink_unicast": {"source": unicast.source, "csv": format_table(unicast)},
                    "downlink_multicast_ms": {"mean": 9.0, "p95": 10.5, "variants": [9, 20, 40]},
                },
            )
        return 0
    if args.action == "calibrate":
        if args.backend != "ns3":
            raise ConfigError(f"unknown calibration backend {args.backend!r}; choose: ns3")
        from conductor.network.ns3_calibration import calibrate

        table = calibrate(
            n_values=_seed_list(args.n),
            payload_bytes=args.payload,
            bandwidth_rb=args.rb,
            seconds=args.sim_seconds,
            seed=args.seed,
        )
        text = format_table(table)
        if args.out:
            args.out.write_text(text)
            console.print(f"wrote {args.out}")
        console.print(text)
        return 0
    raise ConfigError(f"unknown network action {args.action!r}; choose: table, calibrate")


def train_prediction(args: argparse.Namespace) -> int:
    """``conductor train prediction``: log simulator traffic, fit intention points, train."""
    import torch

    from conductor.prediction.data import record_log, training_logs
    from conductor.prediction.model import MTRConfig, MTRLite
    from conductor.prediction.predictor import WEIGHTS
    from conductor.prediction.training import PredTrainConfig, intention_points
    from conductor.prediction.training import train as run_training

    torch.set_num_threads(args.threads)
    runs = training_logs()
    logs = []
    with _progress() as bar:
        task = bar.add_task("logging training traffic", total=len(runs))
        for _, cfg, seed, seconds in runs:
            logs.append(record_log(cfg, seed, seconds))
            bar.advance(task)
    points = intention_points(logs, MTRConfig().intention_points, seed=args.seed)
    model = MTRLite(points)
    out = args.out or WEIGHTS
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"runs": [r[0] for r in runs], "minutes": args.minutes, "torch_threads": args.threads}

    def checkpoint(step: int) -> None:
        torch.save(
            {
                "state_dict": model.state_dict(),
                "intentions": model.intentions,
                "meta": {**meta, "steps": step},
            },
            out,
        )

    with _progress() as bar:
        task = bar.add_task("training", total=None)
        losses = run_training(
            model,
            logs,
            PredTrainConfig(minutes=args.minutes, max_steps=args.steps, seed=args.seed),
            lambda step, loss: bar.update(
                task, completed=step, description=f"training loss {loss:.3f}"
            ),
            checkpoint,
        )
    checkpoint(len(losses))
    _report_training("train prediction", losses, out, args.json)
    return 0


def evaluate_prediction(args: argparse.Namespace) -> int:
    """``conductor eval prediction``."""
    import torch

    from conductor.eval.prediction_eval import evaluate_ground_truth, evaluate_tracker
    from conductor.prediction.data import record_log, validation_logs
    from conductor.prediction.predictor import WEIGHTS, LearnedPredictor

    torch.set_num_threads(args.threads)
    seeds = _seed_list(args.seeds) if args.seeds else (100, 101, 102)
    runs = validation_logs(args.preset, seeds, args.seconds)
    logs = [record_log(cfg, seed, seconds) for _, cfg, seed, seconds in runs]
    predictor = LearnedPredictor.load(logs[0].lanes, args.weights or WEIGHTS)
    with _progress() as bar:
        task = bar.add_task("evaluating prediction", total=None)
        results = {
            "ground-truth histories": evaluate_ground_truth(
                predictor, logs, on_batch=lambda: bar.advance(task)
            )
        }
        results["tracker histories"] = evaluate_tracker(predictor, logs, seed=args.seed)
    for source, table_rows in results.items():
        table = Table(title=f"eval prediction --preset {args.preset}: {source} (metres)")
        for col in (
            "agents / predictor",
            "n",
            "ADE@1s",
            "FDE@1s",
            "ADE@3s",
            "FDE@3s",
            "ADE@5s",
            "FDE@5s",
        ):
            table.add_column(col, justify="right")
        for key, m in table_rows.items():
            table.add_row(
                key.replace("learned-6", "learned (min of 6)"),
                f"{m['n']:.0f}",
                *(f"{m[f'{k}@{s}s']:.2f}" for s in (1, 3, 5) for k in ("ade", "fde")),
            )
        console.print(table)
    if args.json:
        from conductor.cli import write_json

        write_json(
            args.json,
            {
                "command": "eval prediction",
                "preset": args.preset,
                "seeds": list(seeds),
                "results": results,
            },
        )
    return 0


def _edge_models(preset_cfg, seed: int):
    """The shipped perception and prediction models, and the locale's lane segments."""
    from conductor.perception.model import WorldFusion
    from conductor.prediction.data import lane_segments
    from conductor.prediction.predictor import LearnedPredictor

    sim = LocaleSimulator(preset_cfg, seed, lidar="rsu")
    model = WorldFusion.load()
    predictor = LearnedPredictor.load(lane_segments(sim.locale))
    model.warm_up()
    predictor.warm_up()
    return model, predictor


def _run_policy(
    preset_name: str,
    policy_name: str,
    seconds: float,
    seed: int,
    profile_name: str,
    deadline_ms: float,
    label: str,
    recording: Path | None = None,
) -> tuple[list, dict]:
    from conductor.control.controller import ControllerConfig
    from conductor.control.cost_model import profile as load_profile
    from conductor.control.policy import policy as policy_of
    from conductor.edge.pipeline import EdgePipeline
    from conductor.eval.encoded import EncodedFrame, encode_frames, without_clouds
    from conductor.eval.run_locale import run_frames, summarize
    from conductor.network.aoi import AoIModel

    if recording is not None:
        rec = Recording(recording)
        cfg, seed = rec.config, rec.seed
        frames = iter(rec)
        seconds = len(rec) / cfg.frame_rate
    else:
        cfg = preset(preset_name)
        frames = LocaleSimulator(cfg, seed).frames(seconds)
    model, predictor = _edge_models(cfg, seed)
    pipe = EdgePipeline(
        model,
        predictor,
        load_profile(profile_name),
        policy_of(policy_name),
        ControllerConfig(deadline_ms=deadline_ms),
        rng=np.random.default_rng(seed),
    )
    rng = np.random.default_rng(seed + 1)
    total = int(round(seconds * cfg.frame_rate))
    with _progress() as bar:
        # Contributors encode on their own hardware: do all of it first, so the timed
        # edge updates run back to back as on an edge server (not interleaved with the
        # vehicles' encoders and the simulator on this CPU).
        task = bar.add_task("simulating + encoding contributors", total=total)
        encoded = []
        for e in encode_frames(model, frames):
            encoded.append(EncodedFrame(without_clouds(e.frame), e.messages))
            bar.advance(task)
        gc.collect()
        task = bar.add_task(label, total=len(encoded))
        rows = run_frames(pipe, encoded, AoIModel(), rng, lambda _: bar.advance(task))
    summary = summarize(rows, deadline_ms)
    summary["rejected_messages"] = float(sum(pipe.rejected.values()))
    return rows, summary


_RUN_LABELS = {
    "updates": "updates",
    "n_agents_mean": "cooperating agents N, mean",
    "k_cav_mean": "K*_cav, mean",
    "edge_mean_ms": "edge compute, mean ms",
    "edge_p95_ms": "edge compute, p95 ms",
    "edge_over_deadline_pct": "edge > D, % of updates",
    "aoi_mean_ms": "AoI, mean ms",
    "aoi_p95_ms": "AoI, p95 ms",
    "compliance_pct": "AoI <= 300 ms, %",
    "recall": "recall @1.5 m",
    "rsu_occluded_recall": "RSU-occluded recall @1.5 m",
    "tracks_mean": "tracks M, mean",
    "fresh_mean": "fresh predictions, mean",
    "payload_mean_bytes": "world model, mean bytes",
}


def _print_runs(title: str, summaries: dict[str, dict]) -> None:
    table = Table(title=title)
    table.add_column("figure")
    for name in summaries:
        table.add_column(name, justify="right")
    for key, label in _RUN_LABELS.items():
        table.add_row(label, *(f"{s.get(key, float('nan')):.2f}" for s in summaries.values()))
    console.print(table)


def run(args: argparse.Namespace) -> int:
    """``conductor run``: the edge service over a simulated locale; CSV log + summary."""
    import torch

    from conductor.control.policy import policy as policy_of
    from conductor.eval.run_locale import write_log

    torch.set_num_threads(args.threads)
    policy_of(args.policy)  # validate early
    rows, summary = _run_policy(
        args.preset,
        args.policy,
        args.seconds,
        args.seed,
        args.profile,
        args.deadline,
        f"running {args.policy} on {args.preset}",
        args.recording,
    )
    log = args.log or Path(f"runs/{args.preset}-{args.policy}-s{args.seed}.csv")
    write_log(rows, log)
    _print_runs(
        f"run --preset {args.preset} --policy {args.policy} --seconds {args.seconds:g} "
        f"(profile {args.profile}, D = {args.deadline:g} ms)",
        {args.policy: summary},
    )
    console.print(f"per-update log: {log}")
    if args.json:
        from conductor.cli import write_json

        write_json(
            args.json,
            {
                "command": "run",
                "preset": args.preset,
                "policy": args.policy,
                "profile": args.profile,
                "deadline_ms": args.deadline,
                "summary": summary,
                "log": str(log),
            },
        )
    return 0


LOCAL_PROFILE = Path("profiles/local.json")


def profile_command(args: argparse.Namespace) -> int:
    """``conductor profile``: fit the cost model on this machine."""
    import torch

    from conductor.control.profiler import profile_stages

    torch.set_num_threads(args.threads)
    cfg = preset(args.preset)
    model, predictor = _edge_models(cfg, args.seed)
    frames = list(LocaleSimulator(cfg, args.seed).frames(args.frames / cfg.frame_rate))
    with _progress() as bar:
        task = bar.add_task("profiling edge stages", total=None)
        prof = profile_stages(model, predictor, frames, on_step=lambda _: bar.advance(task))
    out = args.out or LOCAL_PROFILE
    out.parent.mkdir(parents=True, exist_ok=True)
    prof.save(out)
    table = Table(title=f"cost profile on this machine ({prof.hardware})")
    for col in ("stage", "intercept ms", "slopes ms/unit", "R²", "samples"):
        table.add_column(col, justify="right")
    for name in ("filter", "fuse", "detect", "track", "predict", "overhead"):
        c = getattr(prof, name)
        table.add_row(
            name,
            f"{c.intercept:.2f}",
            " ".join(f"{s:.3f}" for s in c.slopes),
            f"{c.r2:.3f}",
            str(c.samples),
        )
    console.print(table)
    console.print(f"wrote {out}")
    if args.json:
        from dataclasses import asdict

        from conductor.cli import write_json

        write_json(args.json, {"command": "profile", "profile": asdict(prof), "file": str(out)})
    return 0


def reproduce(args: argparse.Namespace) -> int:
    """``conductor reproduce``: every result of the paper's evaluation, as a report."""
    import platform
    import time

    import torch

    from conductor.eval.experiments import EXPERIMENTS, experiment
    from conductor.eval.experiments.report import write_report
    from conductor.eval.experiments.runner import run_experiments
    from conductor.eval.experiments.size import FULL, QUICK

    names = [n.strip() for n in args.only.split(",")] if args.only else list(EXPERIMENTS)
    for n in names:
        experiment(n)  # validate early
    profile_name = args.profile
    if profile_name == "local":
        profile_name = str(LOCAL_PROFILE)
        if not LOCAL_PROFILE.exists():
            console.print(f"no {LOCAL_PROFILE} yet: profiling this machine first")
            profile_command(
                argparse.Namespace(
                    preset="locale-a", frames=3, seed=100, out=LOCAL_PROFILE, threads=2, json=None
                )
            )
    from conductor.control.cost_model import profile as load_profile

    prof = load_profile(profile_name)
    size = QUICK if args.quick else FULL
    started = time.perf_counter()
    with _progress() as bar:
        tasks: dict[str, Any] = {}

        def on_progress(phase: str, done: int, total: int) -> None:
            label = {"encode": "simulating + encoding", "cells": "policy runs"}[phase]
            if phase not in tasks:
                tasks[phase] = bar.add_task(label, total=total)
            bar.update(tasks[phase], completed=done)

        results = run_experiments(
            names,
            size,
            profile_name,
            args.cache,
            workers=args.workers,
            threads=args.threads,
            on_progress=on_progress,
        )
    minutes = (time.perf_counter() - started) / 60.0
    meta = {
        "command": "reproduce" + (" --quick" if args.quick else ""),
        "size": size.name,
        "profile": prof.name,
        "profile hardware": prof.hardware,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "workers x torch threads": f"{args.workers} x {args.threads}",
        "torch": torch.__version__,
        "date": time.strftime("%Y-%m-%d"),
        "minutes": round(minutes, 1),
    }
    report = write_report(results, args.out, meta)
    for res in results.values():
        table = Table(title=res.title)
        for col in ("figure", "this run", "paper"):
            table.add_column(col, justify="right" if col != "figure" else "left")
        for key, value in res.summary.items():
            paper = res.paper.get(key, float("nan"))
            table.add_row(key, f"{value:.3f}", "" if paper != paper else f"{paper:.3f}")
        console.print(table)
    console.print(f"wrote {report} ({minutes:.1f} min)")
    if args.json:
        from conductor.cli import write_json

        write_json(
            args.json,
            {
                "command": "reproduce",
                "meta": meta,
                "results": {
                    n: {"summary": r.summary, "paper": r.paper} for n, r in results.items()
                },
            },
        )
    return 0
