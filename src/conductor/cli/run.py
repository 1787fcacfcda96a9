"""``conductor run``: one policy of the edge service over a simulated or recorded locale."""

from __future__ import annotations

import argparse
from pathlib import Path

from conductor.cli.options import (
    STUDY_PRESETS,
    add_config,
    add_json,
    add_threads,
    add_timing,
    non_negative,
    seed_value,
)
from conductor.cli.output import console, print_runs, progress, write_json
from conductor.cli.simulate import apply_overrides
from conductor.control.policy import POLICIES


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the edge service over a simulated locale")
    p.add_argument("--preset", choices=STUDY_PRESETS, default="locale-a", help="study locale")
    p.add_argument("--policy", choices=list(POLICIES), default="joint", help="controller policy")
    p.add_argument("--seconds", type=non_negative, default=10.0, help="scene seconds")
    p.add_argument("--seed", type=seed_value, default=100, help="traffic seed (100+ are held out)")
    p.add_argument(
        "--profile", default="paper-a10", help="paper-a10, paper-a10-batched or a cost-profile file"
    )
    p.add_argument("--deadline", type=non_negative, default=130.0, help="D, ms")
    add_timing(p, "measured")
    p.add_argument("--log", type=Path, help="per-update CSV (default runs/PRESET-POLICY-sSEED.csv)")
    p.add_argument("--recording", type=Path, help="replay a recorded folder instead")
    p.add_argument(
        "--weights", type=Path, help="perception weights (default: the shipped ones of the world)"
    )
    add_config(p)
    add_threads(p)
    add_json(p)
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from conductor.control.cost_model import profile as load_profile
    from conductor.core.threads import set_compute_threads
    from conductor.eval.edge_setup import shipped_perception
    from conductor.eval.run_locale import encode_locale, run_policy, write_log
    from conductor.perception.model import WorldFusion
    from conductor.sim.presets import preset, world_of
    from conductor.sim.recording import Recording
    from conductor.sim.simulator import LocaleSimulator

    set_compute_threads(args.threads)
    load_profile(args.profile)  # a bad profile fails before simulating
    if args.recording is not None:
        rec = Recording(args.recording)
        cfg, seed, frames, total = rec.config, rec.seed, iter(rec), len(rec)
    else:
        cfg, seed = apply_overrides(preset(args.preset), args.config, args.world), args.seed
        frames = LocaleSimulator(cfg, seed).frames(args.seconds)
        total = int(round(args.seconds * cfg.frame_rate))
    if args.weights is not None:
        model = WorldFusion.load(args.weights)
        model.warm_up()
    else:
        model = shipped_perception(world_of(cfg))
    with progress() as bar:
        task = bar.add_task("simulating + encoding contributors", total=total)
        encoded = encode_locale(model, frames, lambda _: bar.advance(task))
        task = bar.add_task(f"running {args.policy}", total=len(encoded))
        rows, summary = run_policy(
            encoded,
            cfg,
            seed,
            args.policy,
            args.profile,
            args.deadline,
            args.timing,
            on_update=lambda _row: bar.advance(task),
        )
    log = args.log or Path(f"runs/{cfg.name}-{args.policy}-s{seed}.csv")
    write_log(rows, log)
    print_runs(
        f"run --preset {cfg.name} --policy {args.policy} ({len(encoded)} frames, profile "
        f"{args.profile}, D = {args.deadline:g} ms, {args.timing} edge times)",
        {args.policy: summary},
    )
    console.print(f"per-update log: {log}")
    if args.json:
        write_json(
            args.json,
            {
                "command": "run",
                "preset": cfg.name,
                "policy": args.policy,
                "profile": args.profile,
                "deadline_ms": args.deadline,
                "timing": args.timing,
                "threads": args.threads,
                "summary": summary,
                "log": str(log),
            },
        )
    return 0
