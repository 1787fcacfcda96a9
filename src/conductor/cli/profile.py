"""``conductor profile``: fit the edge's cost model (eq. 1) on this machine."""

from __future__ import annotations

import argparse
from dataclasses import asdict
from pathlib import Path

from conductor.cli.options import (
    STUDY_PRESETS,
    add_json,
    add_threads,
    add_world,
    positive_int,
    seed_value,
)
from conductor.cli.output import console, figure_table, progress, write_json

LOCAL_PROFILE = Path("profiles/local.json")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("profile", help="fit the edge cost model on this machine")
    p.add_argument("--preset", choices=STUDY_PRESETS, default="locale-a", help="frames from")
    p.add_argument("--frames", type=positive_int, default=3, help="frames to time")
    p.add_argument("--seed", type=seed_value, default=100, help="traffic seed")
    p.add_argument("--out", type=Path, default=LOCAL_PROFILE, help="profile file to write")
    add_world(p)
    add_threads(p)
    add_json(p)
    p.set_defaults(handler=profile)


def write_profile(
    preset_name: str, frames: int, seed: int, out: Path, threads: int, world: str | None = None
):
    """Profile this machine (on ``preset_name`` in ``world``, default the default one)
    and write the profile file; returns the profile."""
    from conductor.core.threads import set_compute_threads
    from conductor.eval.edge_setup import profile_locale
    from conductor.sim.presets import DEFAULT_WORLD, in_world, preset

    set_compute_threads(threads)
    with progress() as bar:
        task = bar.add_task("profiling edge stages", total=None)
        config = in_world(preset(preset_name), world or DEFAULT_WORLD)
        prof = profile_locale(config, seed, frames, lambda _: bar.advance(task))
    out.parent.mkdir(parents=True, exist_ok=True)
    prof.save(out)
    return prof


def resolve_profile(name: str, world: str | None = None) -> str:
    """A cost profile's name or file; "local" is this machine's, profiled (``conductor
    profile``'s defaults) on first use and cached in ``profiles/local.json``."""
    if name != "local":
        return name
    if not LOCAL_PROFILE.exists():
        console.print(f"no {LOCAL_PROFILE} yet: profiling this machine first")
        write_profile("locale-a", 3, 100, LOCAL_PROFILE, threads=2, world=world)
    return str(LOCAL_PROFILE)


def profile(args: argparse.Namespace) -> int:
    prof = write_profile(args.preset, args.frames, args.seed, args.out, args.threads, args.world)
    rows = []
    for name in ("filter", "plan", "fuse", "detect", "track", "predict", "overhead"):
        c = getattr(prof, name)
        slopes = " ".join(f"{s:.3f}" for s in c.slopes)
        rows.append([name, f"{c.intercept:.2f}", slopes, f"{c.r2:.3f}", str(c.samples)])
    cols = ["stage", "intercept ms", "slopes ms/unit", "R²", "samples"]
    console.print(figure_table(f"cost profile on this machine ({prof.hardware})", cols, rows))
    console.print(f"wrote {args.out}")
    if args.json:
        write_json(
            args.json, {"command": "profile", "profile": asdict(prof), "file": str(args.out)}
        )
    return 0
