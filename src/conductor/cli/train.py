"""``conductor train perception|prediction``: train a model on simulator data."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from conductor.cli.options import (
    add_json,
    add_threads,
    add_world,
    non_negative,
    non_negative_int,
    positive_int,
    seed_value,
)
from conductor.cli.output import console, figure_table, progress, write_json
from conductor.perception.canvas import CANVASES


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a model on simulator data")
    p.add_argument("what", choices=("perception", "prediction"), help="the model to train")
    p.add_argument("--minutes", type=non_negative, default=60.0, help="wall-time budget")
    p.add_argument("--steps", type=positive_int, default=1_000_000, help="at most this many")
    p.add_argument(
        "--calibrate-only",
        action="store_true",
        help="perception: only choose the fusion's confidence weight β of --out (or the "
        "shipped weights) on the calibration seeds",
    )
    p.add_argument(
        "--data", type=Path, default=Path("data/perception"), help="perception: frame store"
    )
    p.add_argument(
        "--data-scale", type=non_negative, default=1.0, help="perception: run-length factor"
    )
    p.add_argument(
        "--sweep-locales",
        type=non_negative_int,
        default=16,
        help="perception: sweep geometries in the training split (0 .. N-1, N ≤ 100)",
    )
    p.add_argument("--out", type=Path, help="weights file (default: the shipped one)")
    p.add_argument(
        "--init",
        type=Path,
        help="perception: start from these weights (a warm restart: the learning-rate "
        "schedule starts again) instead of a fresh model; the new meta records the chain",
    )
    p.add_argument(
        "--canvas",
        choices=CANVASES,
        help="perception: the axes each agent rasterises in (perception.canvas): its "
        "sensor's, or the locale's (turned by its reported yaw). Default: locale for a "
        "fresh model, the weights' own with --init or --calibrate-only; given with "
        "either, it converts those weights",
    )
    add_world(p)
    add_threads(p)
    p.add_argument("--seed", type=seed_value, default=0, help="training seed")
    add_json(p)
    p.set_defaults(handler=train)


def train(args: argparse.Namespace) -> int:
    return train_prediction(args) if args.what == "prediction" else train_perception(args)


def train_perception(args: argparse.Namespace) -> int:
    """Record the training split, train, then choose the fusion's β."""
    from conductor.core.threads import set_compute_threads
    from conductor.perception.dataset import FramePool, record_runs, training_runs
    from conductor.perception.model import PerceptionConfig, WorldFusion, weights_for
    from conductor.perception.training import TrainConfig
    from conductor.perception.training import train as run_training

    set_compute_threads(args.threads)
    out = args.out or weights_for(args.world)
    sidecar = out.with_suffix(".json")
    if args.calibrate_only:
        model = with_canvas(WorldFusion.load(out), args.canvas)
        meta = {**model.meta, "fusion_calibration": calibrate(model, args.world)}
        model.save(out, meta)
        extra = json.loads(sidecar.read_text()) if sidecar.exists() else {}
        sidecar.write_text(json.dumps({**extra, **meta}, indent=2))
        return 0
    data = args.data / "train"
    runs = training_runs(args.data_scale, args.world, args.sweep_locales)
    total = sum(int(round(r.seconds * r.config.frame_rate)) for r in runs)
    with progress() as bar:
        task = bar.add_task("recording training frames", total=total)
        record_runs(runs, data, on_frame=lambda: bar.advance(task))
    pool = FramePool([data / r.name for r in runs])
    if args.init:
        model = with_canvas(WorldFusion.load(args.init), args.canvas)
    else:
        model = WorldFusion(PerceptionConfig(canvas=args.canvas or "locale"))
    cfg = TrainConfig(minutes=args.minutes, max_steps=args.steps, seed=args.seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "frames": len(pool),
        "runs": [r.name for r in runs],
        "minutes": args.minutes,
        "torch_threads": args.threads,
        "seed": args.seed,
        "yaw_aug_share": cfg.yaw_aug_share,
        "pose_aug": [cfg.pose_aug_share, cfg.pose_aug_max_sigma],
        "delay_aug": [cfg.delay_aug_share, cfg.delay_aug_max_frames],
        "world": args.world,
        "canvas": model.config.canvas,
    }
    if args.init:
        meta["init"] = warm_start_record(model.meta, args.init)
    with progress() as bar:
        task = bar.add_task("training", total=None)
        losses = run_training(
            model,
            pool,
            len(pool),
            cfg,
            lambda step, loss: bar.update(
                task, completed=step, description=f"training loss {loss:.3f}"
            ),
            lambda step: model.save(out, {**meta, "steps": step}),
        )
    meta["steps"] = len(losses)
    meta["fusion_calibration"] = calibrate(model, args.world)
    model.save(out, meta)
    summary = report_training("train perception", losses, out, args.json, frames=len(pool))
    sidecar.write_text(json.dumps({**meta, **summary}, indent=2))
    return 0


def with_canvas(model, canvas: str | None):
    """``model`` rasterising in ``canvas`` (unchanged if None)."""
    if canvas is not None and canvas != model.config.canvas:
        model.config = dataclasses.replace(model.config, canvas=canvas)
    return model


def warm_start_record(prior: dict, path: Path) -> dict:
    """What a warm-started run started from: the file and the stages of training before it
    (their minutes and steps, oldest first), so the total cost stays on record."""
    chain = list(prior.get("init", {}).get("chain", []))
    chain.append(
        {
            "file": path.name,
            "minutes": prior.get("minutes"),
            "steps": prior.get("steps"),
            "seed": prior.get("seed"),
        }
    )
    return {"from": path.name, "chain": chain}


def calibrate(model, world: str = "ideal") -> dict:
    """Choose the fusion's confidence weight β on the calibration seeds (in ``world``);
    print the table."""
    from conductor.perception.calibration import CALIBRATION_SEEDS, calibrate_on_validation

    with progress() as bar:
        task = bar.add_task("calibrating the fusion's confidence weight", total=None)
        cal = calibrate_on_validation(model, on_frame=lambda: bar.advance(task), world=world)
    rows = []
    for beta, ap in cal["ap50"].items():
        mark = " (learned)" if abs(float(beta) - round(cal["learned"], 4)) < 1e-9 else ""
        mark += " ← chosen" if float(beta) == cal["chosen"] else ""
        rows.append([f"{beta}{mark}", f"{ap:.3f}"])
    title = f"fusion confidence weight β (locale-b seeds {CALIBRATION_SEEDS})"
    console.print(figure_table(title, ["β", "AP@0.5, RSU + all CAVs"], rows))
    return cal


def report_training(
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
        curve = losses[:: max(1, len(losses) // 200)]
        write_json(json_path, {"command": command, **summary, "loss_curve": curve})
    return summary


def train_prediction(args: argparse.Namespace) -> int:
    """Log simulator traffic, fit intention points, train."""
    from conductor.core.threads import set_compute_threads
    from conductor.prediction.data import record_log, training_logs
    from conductor.prediction.model import MTRConfig, MTRLite
    from conductor.prediction.predictor import WEIGHTS, LearnedPredictor
    from conductor.prediction.training import PredTrainConfig, intention_points
    from conductor.prediction.training import train as run_training

    set_compute_threads(args.threads)
    runs = training_logs()
    logs = []
    with progress() as bar:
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
        LearnedPredictor.save(model, out, {**meta, "steps": step})

    with progress() as bar:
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
    report_training("train prediction", losses, out, args.json)
    return 0
