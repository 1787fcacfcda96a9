"""``conductor demo``: the main job — locale-b with the shipped weights, Static-all,
Joint and the paper's Algorithm 1 (``joint-paper``) side by side, per-update logs and a
picture of the published world model."""

from __future__ import annotations

import argparse
from pathlib import Path

from conductor.cli.options import (
    add_json,
    add_threads,
    add_timing,
    add_world,
    non_negative,
    seed_value,
)
from conductor.cli.output import CliError, console, print_runs, progress, write_json

POLICIES = ("static-all", "joint", "joint-paper")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the main job on the built-in simulator")
    p.add_argument("--out", type=Path, default=Path("demo-out"), help="output folder")
    p.add_argument("--seconds", type=non_negative, default=3.0, help="scene seconds")
    p.add_argument("--seed", type=seed_value, default=100, help="traffic seed (100+ are held out)")
    p.add_argument(
        "--profile",
        default="paper-a10",
        help="cost profile the controller plans with: paper-a10, paper-a10-batched (its "
        "tracking 4.5x faster, as the paper's batched tracker), local (this machine, "
        "profiled on first use and cached) or a file; measured edge times need a profile "
        "of this machine",
    )
    p.add_argument(
        "--hindsight",
        action="store_true",
        help="also run the occlusion-aware selector at every fixed K_cav (and at all the "
        "CAVs inside its gate) and report how far Joint's RSU-occluded recall is below "
        "the best one that keeps every update within 300 ms (the best configuration "
        "chosen in hindsight)",
    )
    add_timing(p, "modelled")
    add_world(p)
    add_threads(p)
    add_json(p)
    p.set_defaults(handler=demo)


def demo(args: argparse.Namespace) -> int:
    from rich.progress import TaskID

    from conductor.cli.profile import resolve_profile
    from conductor.control.cost_model import profile as load_profile
    from conductor.core.contracts import Frame
    from conductor.core.threads import set_compute_threads
    from conductor.edge import wire
    from conductor.edge.pipeline import StepResult
    from conductor.eval.edge_setup import shipped_perception
    from conductor.eval.run_locale import UpdateRow, encode_locale, run_policy, write_log
    from conductor.perception.encoded import EncodedFrame
    from conductor.sim.bev_view import render_bev
    from conductor.sim.presets import in_world, preset, world_of
    from conductor.sim.simulator import LocaleSimulator

    set_compute_threads(args.threads)
    if args.timing == "measured" and args.profile.startswith("paper-a10"):
        raise CliError(
            "measured edge times with the paper-a10 profile would plan for an A10's costs "
            "this machine never pays: use --profile local (or a file), or --timing modelled"
        )
    profile_name = resolve_profile(args.profile, args.world)
    load_profile(profile_name)  # a bad profile fails before simulating
    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"cannot create {out}: {exc.strerror}") from exc
    cfg = in_world(preset("locale-b"), args.world)
    total = int(round(args.seconds * cfg.frame_rate))
    if total < 1:
        raise CliError(f"--seconds {args.seconds:g} gives no frame; run at least 0.1 s")
    sim = LocaleSimulator(cfg, args.seed)
    summaries: dict[str, dict] = {}
    captured: dict = {}
    with progress() as bar:
        task = bar.add_task("simulating + encoding contributors", total=total)
        with_clouds: dict = {}  # the last frame with its sweeps, for the picture

        def keep_sweeps(e: EncodedFrame) -> None:
            with_clouds.clear()
            with_clouds[e.frame.index] = e.frame
            bar.advance(task)

        model = shipped_perception(world_of(cfg))
        encoded = encode_locale(model, sim.frames(args.seconds), keep_sweeps)
        for name in POLICIES:
            task = bar.add_task(f"demo: {name} on locale-b", total=len(encoded))

            def advance(_row: UpdateRow, task: TaskID = task) -> None:
                bar.advance(task)

            def keep(result: StepResult, frame: Frame, name: str = name) -> None:
                captured[name] = (result, frame)

            rows, summaries[name] = run_policy(
                encoded,
                cfg,
                args.seed,
                name,
                profile=profile_name,
                timing=args.timing,
                on_update=advance,
                on_result=keep,
            )
            write_log(rows, out / f"{name}.csv")
        hindsight = (
            _hindsight(encoded, cfg, args, profile_name, summaries, bar) if args.hindsight else None
        )
    times = (
        f"stage times modelled from {args.profile}"
        if args.timing == "modelled"
        else f"this machine's measured stage times, planned with {args.profile}"
    )
    print_runs(
        f"demo: locale-b, {args.seconds:g} s, seed {args.seed}; {times}; D = 130 ms "
        f"(joint: adapted to the network from there); {args.threads} torch threads",
        summaries,
    )
    payload = {
        "command": "demo",
        "preset": "locale-b",
        "seconds": args.seconds,
        "seed": args.seed,
        "timing": args.timing,
        "profile": args.profile,
        "threads": args.threads,
        "policies": summaries,
    }
    if hindsight is not None:
        payload["hindsight"] = hindsight
        _print_hindsight(hindsight)
    write_json(out / "summary.json", payload)
    if args.json:
        write_json(args.json, payload)
    if "joint" not in captured:
        console.print(f"no update published (every RSU message was lost); wrote {out}")
        return 0
    result, frame = captured["joint"]
    frame = with_clouds.get(frame.index, frame)  # draw the sweeps when they were kept
    back = wire.deserialize(result.payload).world  # as a vehicle reads it
    picture = render_bev(
        frame,
        sim.locale,
        out / "bev.png",
        tracks=back.tracks,
        forecast=back.forecast,
        title=f"Joint world model, locale-b t={frame.t:.1f}s: {len(back.tracks)} tracks, "
        f"K*_cav={back.k_cav} of {len(frame.agents) - 1} CAVs",
    )
    console.print(f"wrote {picture}, per-update logs and {out / 'summary.json'}")
    return 0


def _hindsight(encoded, cfg, args, profile_name: str, summaries: dict, bar) -> dict:
    """Fixed K_cav runs of the occlusion-aware selector; Joint's shortfall against the
    best compliant one (``controller_hindsight``'s rule, on the demo's scene)."""
    from conductor.eval.experiments.controller_hindsight import (
        ALL_IN_GATE,
        FIXED_K,
        best_compliant,
    )
    from conductor.eval.run_locale import run_policy

    cavs = max(len(e.frame.agents) - 1 for e in encoded)
    fixed: dict[str, dict] = {}
    ks = {f"fixed-{k}": k for k in FIXED_K if k < cavs} | {"fixed-all": ALL_IN_GATE}
    task = bar.add_task("demo: fixed K_cav (hindsight)", total=len(ks))
    for name, k in ks.items():
        _, fixed[name] = run_policy(
            encoded,
            cfg,
            args.seed,
            "occlusion-aware",
            profile=profile_name,
            timing=args.timing,
            fixed_k=k,
        )
        bar.advance(task)
    figures = {n: _compliance_recall(s) for n, s in fixed.items()}
    best = best_compliant(figures)  # static-all fuses beyond the gate: not a candidate
    figures["static-all"] = _compliance_recall(summaries["static-all"])
    ref = figures[best][1] if best else float("nan")
    return {
        "fixed": {
            n: {"compliance_pct": 100 * c, "det_rsu_occluded_recall": r}
            for n, (c, r) in figures.items()
        },
        "best_fixed": best,
        "best_fixed_recall": ref,
        "shortfall": {
            p: ref - _compliance_recall(summaries[p])[1] for p in ("joint", "joint-paper")
        },
    }


def _compliance_recall(summary: dict) -> tuple[float, float]:
    return summary["compliance_pct"] / 100.0, summary["det_rsu_occluded_recall"]


def _print_hindsight(h: dict) -> None:
    from conductor.cli.output import figure_table

    rows = [
        [
            n,
            f"{f['compliance_pct']:.1f}",
            f"{f['det_rsu_occluded_recall']:.3f}",
            "best" if n == h["best_fixed"] else "",
        ]
        for n, f in h["fixed"].items()
    ]
    console.print(
        figure_table(
            "hindsight: fixed K_cav (occlusion-aware; all = every CAV in its 50 m gate), "
            "and static-all (no gate, not a candidate)",
            ["cell", "AoI ≤ 300 ms %", "RSU-occl. recall (det.)", ""],
            rows,
        )
    )
    short = ", ".join(f"{p} {v:+.3f}" for p, v in h["shortfall"].items())
    console.print(
        f"below the best compliant fixed K_cav ({h['best_fixed']}, "
        f"{h['best_fixed_recall']:.3f}): {short}"
    )
