"""``conductor eval detection|tracking|prediction|robustness``: a stage on held-out
simulator data (robustness: detection under pose error and contributor delay)."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

from conductor.cli.options import (
    PRESETS,
    add_box_refine,
    add_config,
    add_encoder_dtype,
    add_json,
    add_lattice,
    add_threads,
    add_warp_sampling,
    image_path,
    non_negative,
    positive_int,
    seed_value,
    unit_interval,
)
from conductor.cli.output import (
    CliError,
    console,
    figure_table,
    int_list,
    progress,
    write_json,
)
from conductor.cli.simulate import apply_overrides

DEFAULT_PRESET = {
    "detection": "locale-b",
    "tracking": "locale-a",
    "prediction": "locale-b",
    "robustness": "locale-b",
}
DEFAULT_SECONDS = {"detection": 3.0, "tracking": 20.0, "prediction": 60.0, "robustness": 2.0}
HELD_OUT = "100,101,102"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate a stage on held-out simulator data")
    p.add_argument("what", choices=tuple(DEFAULT_PRESET), help="the stage to evaluate")
    p.add_argument(
        "--preset",
        choices=PRESETS,
        help="locale (default: locale-a for tracking, locale-b otherwise; sweep: --seeds are "
        "sweep geometries)",
    )
    p.add_argument("--seeds", default=HELD_OUT, help="comma-separated held-out traffic seeds")
    p.add_argument(
        "--seconds",
        type=non_negative,
        help="scene seconds per seed (default: 3 detection, 20 tracking, 60 prediction)",
    )
    p.add_argument("--k", type=positive_int, default=4, help="CAVs of the random-K setting")
    p.add_argument(
        "--precision",
        type=unit_interval,
        default=0.9,
        help="detection: the precision at which recalls are also compared",
    )
    p.add_argument("--weights", type=Path, help="weights file (default: the shipped one)")
    p.add_argument(
        "--detections",
        choices=("noisy-gt", "rsu-only", "rsu+all"),
        default="noisy-gt",
        help="tracking: what the tracker is fed: noisy ground truth, or the shipped "
        "perception on the simulated sweeps (the RSU alone, or fused with every CAV)",
    )
    p.add_argument(
        "--tracker-gate",
        choices=("time", "fixed"),
        default="time",
        help="tracking: the tracker's centre gate: grown with the time since each track was "
        "last matched (default), or wave 1's fixed 4 m at every update",
    )
    p.add_argument(
        "--tracker-confirm",
        choices=("hits", "streak"),
        default="streak",
        help="tracking: a track is output after 3 consecutive matches (SORT's and "
        "AB3DMOT's hit streak; default), or after 3 matches in all (wave 1)",
    )
    p.add_argument(
        "--tracker-lateral",
        choices=("ellipse", "circle"),
        default="ellipse",
        help="tracking: a moving track's gate is an ellipse along its velocity that allows "
        "TrackerConfig.lateral_gate_speed of drift across it (default), or the time gate's "
        "circle both ways",
    )
    add_config(p)
    add_threads(p)
    add_encoder_dtype(p)
    add_warp_sampling(p)
    add_box_refine(
        p,
        note=". detection and robustness report the fused map's boxes unrefined and refined by "
        "both rules whenever the contributors uplink boxes, so on and add give the same "
        "tables there and off leaves the refined rows equal to the unrefined ones; tracking "
        "runs the rule named (prediction uses no perception)",
    )
    add_lattice(p)
    p.add_argument("--seed", type=seed_value, default=0, help="seed of the random choices")
    p.add_argument(
        "--pose-sigmas",
        default="0,0.2,0.4,0.6",
        help="robustness: CAV localization errors, metres (and the same in degrees of yaw)",
    )
    p.add_argument(
        "--delays", default="0,100,200,300", help="robustness: CAV message ages, milliseconds"
    )
    p.add_argument(
        "--plot",
        type=image_path,
        help="detection: draw every setting's precision-recall curves to FILE; robustness: "
        "draw the sweeps",
    )
    p.add_argument(
        "--score-region",
        choices=("grid", "every-box"),
        default="grid",
        help="detection, robustness: grid scores only the boxes inside the region the ground "
        "truth covers (the RSU's grid within the locale's radius), as the field crops both "
        "to one range; every-box also counts late fusion's boxes beyond it as false "
        "positives (every figure before 2026-12-25; decisions/2026-12-25-eval-region.md)",
    )
    add_json(p)
    p.set_defaults(handler=evaluate)


def evaluate(args: argparse.Namespace) -> int:
    args.preset = args.preset or DEFAULT_PRESET[args.what]
    if args.seconds is None:
        args.seconds = DEFAULT_SECONDS[args.what]
    seeds = int_list(args.seeds)
    handler = {
        "detection": _detection,
        "tracking": _tracking,
        "prediction": _prediction,
        "robustness": _robustness,
    }
    return handler[args.what](args, seeds)


def _apply_model_options(model, args: argparse.Namespace) -> None:
    """``--encoder-dtype``, ``--warp-sampling``, ``--lattice`` and ``--box-refine`` on
    the loaded model."""
    model.set_encoder_dtype(args.encoder_dtype).set_warp_sampling(args.warp_sampling)
    model.set_lattice(args.lattice == "on").set_box_refine(args.box_refine)


def _locale_radius(runs) -> float:
    """The locale radius the runs' ground truth scores within (``--config`` can change
    it), so that ``--score-region grid`` crops the detections at the same one."""
    radii = {r.config.geometry.locale_radius for r in runs}
    if len(radii) != 1:
        raise CliError(f"the runs' locales have different radii ({sorted(radii)}): one at a time")
    return radii.pop()


def _cropped(args: argparse.Namespace) -> bool:
    """``--score-region``: whether only the boxes inside the scored region count."""
    return bool(args.score_region == "grid")


def _detection(args: argparse.Namespace, seeds: tuple[int, ...]) -> int:
    from conductor.core.threads import set_compute_threads
    from conductor.eval.detection_eval import EvalConfig, evaluate_detection
    from conductor.perception.dataset import simulated_frames, validation_runs
    from conductor.perception.model import WorldFusion, weights_for
    from conductor.sim.presets import world_of

    set_compute_threads(args.threads)
    runs = validation_runs(args.preset, seeds, args.seconds)
    runs = [replace(r, config=apply_overrides(r.config, args.config, args.world)) for r in runs]
    model = WorldFusion.load(args.weights or weights_for(world_of(runs[0].config)))
    _apply_model_options(model, args)
    total, frames = simulated_frames(runs)
    with progress() as bar:
        task = bar.add_task("evaluating detection", total=total)
        result = evaluate_detection(
            model,
            frames,
            EvalConfig(
                random_k=args.k,
                seed=args.seed,
                matched_precision=args.precision,
                crop_detections=_cropped(args),
                locale_radius_m=_locale_radius(runs),
            ),
            lambda: bar.advance(task),
        )
    p = f"{args.precision:g}"
    keys = {
        "AP@0.3": "ap@0.3",
        "AP@0.5": "ap@0.5",
        "AP@0.7": "ap@0.7",
        "recall@1.5m": "recall",
        "precision@1.5m": "precision",
        "RSU-occluded recall": "rsu_occluded_recall",
        "RSU-hidden recall": "rsu_hidden_recall",
        f"recall @P≥{p}": "recall_at_precision",
        f"RSU-occluded @P≥{p}": "rsu_occluded_recall_at_precision",
        f"RSU-hidden @P≥{p}": "rsu_hidden_recall_at_precision",
    }
    rows = [
        [name, *(f"{m[k]:.3f}" for k in keys.values())] for name, m in result["settings"].items()
    ]
    title = (
        f"eval detection --preset {args.preset} --seeds {','.join(map(str, seeds))}"
        f" ({result['frames']} frames, global ranking)"
    )
    console.print(figure_table(title, ["setting", *keys], rows))

    def ratio(x: float | None) -> str:
        return "unbounded" if x is None else f"{x:.2f}×"

    gain = [
        [
            row["flag"],
            f"P≥{p}" if row["operating_point"] == "matched precision" else row["operating_point"],
            f"{row['rsu-only']:.3f}",
            f"{row['rsu+all']:.3f}",
            ratio(row["ratio"]),
            ratio(row["ceiling"]),
        ]
        for row in result["occlusion_gain"]
    ]
    cols = ["flag", "operating point", "RSU only", "RSU + all", "ratio", "largest possible"]
    console.print(figure_table("RSU-occluded recall, RSU + all CAVs over RSU only", cols, gain))
    sizes = result["message_bytes"]
    console.print(
        f"message bytes: p50 {sizes['p50']:.0f}, p95 {sizes['p95']:.0f}, max {sizes['max']:.0f}"
    )
    if args.plot:
        from conductor.eval.detection_eval import plot_pr_curves

        plot_pr_curves(result["pr_curves"], args.plot)
        console.print(f"wrote {args.plot}")
    if args.json:
        write_json(
            args.json,
            {
                "command": "eval detection",
                "preset": args.preset,
                "seeds": list(seeds),
                "score_region": args.score_region,
                **result,
            },
        )
    return 0


def _robustness(args: argparse.Namespace, seeds: tuple[int, ...]) -> int:
    from conductor.core.threads import set_compute_threads
    from conductor.eval.detection_eval import EvalConfig
    from conductor.eval.robustness import METRICS, SETTINGS, conditions, plot, robustness_sweep
    from conductor.perception.dataset import validation_runs
    from conductor.perception.model import WorldFusion, weights_for
    from conductor.sim.presets import world_of

    sigmas = _float_list(args.pose_sigmas, "--pose-sigmas", 10.0)
    delays = int_list(args.delays, "--delays")
    if any(d < 0 or d % 100 for d in delays):
        raise CliError("--delays: each must be a non-negative multiple of 100 ms (one frame)")
    set_compute_threads(args.threads)
    runs = validation_runs(args.preset, seeds, args.seconds)
    runs = [replace(r, config=apply_overrides(r.config, args.config, args.world)) for r in runs]
    model = WorldFusion.load(args.weights or weights_for(world_of(runs[0].config)))
    _apply_model_options(model, args)
    per_run = sum(int(round(r.seconds * r.config.frame_rate)) for r in runs)
    with progress() as bar:
        task = bar.add_task("robustness", total=per_run * len(conditions(sigmas, delays)))
        cfg = EvalConfig(
            random_k=args.k,
            seed=args.seed,
            crop_detections=_cropped(args),
            locale_radius_m=_locale_radius(runs),
        )
        rows = robustness_sweep(model, runs, sigmas, delays, cfg, lambda: bar.advance(task))
    header = ["σ (m, °)", "delay ms", "frames"]
    header += [f"{s} {m.upper()}" for s in SETTINGS for m in METRICS]
    table = [
        [f"{r['sigma']:g}", str(r["delay_ms"]), str(r["frames"])]
        + [f"{r[s][m]:.3f}" for s in SETTINGS for m in METRICS]
        for r in rows
    ]
    title = f"eval robustness --preset {args.preset} --seeds {','.join(map(str, seeds))}"
    console.print(figure_table(title, header, table))
    if args.plot:
        plot(rows, args.plot)
        console.print(f"wrote {args.plot}")
    if args.json:
        write_json(
            args.json,
            {"command": "eval robustness", "preset": args.preset, "seeds": list(seeds),
             "seconds": args.seconds, "score_region": args.score_region, "rows": rows},
        )  # fmt: skip
    return 0


def _float_list(text: str, option: str, high: float) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise CliError(f"{option}: comma-separated numbers, got {text!r}") from None
    if not values or any(not 0 <= v <= high for v in values):
        raise CliError(f"{option}: each must lie in [0, {high:g}]")
    return values


def _tracking(args: argparse.Namespace, seeds: tuple[int, ...]) -> int:
    """MOTA / ID switches per sequence on noisy ground truth or on the detector."""
    from conductor.core.threads import set_compute_threads
    from conductor.eval.tracking_eval import (
        DetectionNoise,
        detector_source,
        evaluate_sequence,
        noisy_source,
    )
    from conductor.perception.model import WorldFusion, weights_for
    from conductor.sim.presets import preset, world_of
    from conductor.sim.simulator import LocaleSimulator
    from conductor.tracking.config import TrackerConfig

    default = TrackerConfig()

    if args.preset == "sweep":
        raise CliError("eval tracking runs on a study locale: --preset locale-a or locale-b")
    cfg = apply_overrides(preset(args.preset), args.config, args.world)
    noise = DetectionNoise()
    model = None
    if args.detections != "noisy-gt":
        set_compute_threads(args.threads)
        model = WorldFusion.load(args.weights or weights_for(world_of(cfg)))
        _apply_model_options(model, args)
    rows: list[dict[str, Any]] = []
    with progress() as bar:
        frames_per = int(round(args.seconds * cfg.frame_rate))
        task = bar.add_task("evaluating tracking", total=frames_per * len(seeds))
        for seed in seeds:
            if model is None:
                sim = LocaleSimulator(cfg, seed, lidar="rsu")
                source = noisy_source(noise, seed)
            else:
                sim = LocaleSimulator(cfg, seed)
                source = detector_source(model, args.detections)
            result = evaluate_sequence(
                sim.frames(args.seconds),
                source,
                config=TrackerConfig(
                    gate_scaling=args.tracker_gate,
                    confirm_on=args.tracker_confirm,
                    lateral_gate_speed=(
                        None if args.tracker_lateral == "circle" else default.lateral_gate_speed
                    ),
                ),
                on_frame=lambda: bar.advance(task),
            )
            rows.append({"sequence": f"{args.preset}-s{seed}", **result})
    cols = ["sequence", "frames", "MOTA", "MOTP (m)", "ID switches", "IDF1", "tracks", "update ms"]
    table = [
        [
            r["sequence"],
            f"{r['frames']:.0f}",
            f"{r['mota']:.3f}",
            f"{r['motp']:.3f}",
            f"{r['id_switches']:.0f}",
            f"{r['idf1']:.3f}",
            f"{r['tracks_mean']:.1f}",
            f"{r['update_ms_mean']:.2f}",
        ]
        for r in rows
    ]
    source_text = (
        "noise: pos 0.2 m, yaw 3 deg, 10% missed, 1 false positive/frame"
        if model is None
        else f"detections: the shipped perception, {args.detections}, {args.world} world"
    )
    title = (
        f"eval tracking --preset {args.preset} ({source_text}; {args.tracker_gate} tracker "
        f"gate, {args.tracker_lateral}, confirmed on {args.tracker_confirm}; scored with a "
        "2 m gate)"
    )
    console.print(figure_table(title, cols, table))
    if args.json:
        write_json(
            args.json,
            {
                "command": "eval tracking",
                "preset": args.preset,
                "detections": args.detections,
                "world": args.world,
                "tracker_gate": args.tracker_gate,
                "tracker_confirm": args.tracker_confirm,
                "tracker_lateral": args.tracker_lateral,
                "sequences": rows,
            },
        )
    return 0


def _prediction(args: argparse.Namespace, seeds: tuple[int, ...]) -> int:
    from conductor.core.threads import set_compute_threads
    from conductor.eval.prediction_eval import evaluate_ground_truth, evaluate_tracker
    from conductor.prediction.data import record_log, validation_logs
    from conductor.prediction.predictor import WEIGHTS, LearnedPredictor

    set_compute_threads(args.threads)
    runs = validation_logs(args.preset, seeds, args.seconds)
    logs = [
        record_log(apply_overrides(cfg, args.config, args.world), seed, seconds)
        for _, cfg, seed, seconds in runs
    ]
    predictor = LearnedPredictor.load(logs[0].lanes, args.weights or WEIGHTS)
    with progress() as bar:
        task = bar.add_task("evaluating prediction", total=None)
        results = {
            "ground-truth histories": evaluate_ground_truth(
                predictor, logs, on_batch=lambda: bar.advance(task)
            )
        }
        results["tracker histories"] = evaluate_tracker(predictor, logs, seed=args.seed)
    cols = ["agents / predictor", "n", "ADE@1s", "FDE@1s", "ADE@3s", "FDE@3s", "ADE@5s", "FDE@5s"]
    for source, table_rows in results.items():
        rows = [
            [
                key.replace("learned-6", "learned (min of 6)"),
                f"{m['n']:.0f}",
                *(f"{m[f'{k}@{s}s']:.2f}" for s in (1, 3, 5) for k in ("ade", "fde")),
            ]
            for key, m in table_rows.items()
        ]
        title = f"eval prediction --preset {args.preset}: {source} (metres)"
        console.print(figure_table(title, cols, rows))
    if args.json:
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
