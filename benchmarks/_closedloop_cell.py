"""The options of the benchmarks that time closed-loop tasks on one scenario cell."""

from __future__ import annotations

import argparse


def cell_parser(description: str | None) -> argparse.ArgumentParser:
    """A parser with the cell (scenario, visibility, load), the seeds, the worker pool
    and ``--json``; dev seeds 0 and 1 of LTAP/OD occluded, load 12, by default."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--scenario", default="ltap", choices=["ltap", "scp", "overtake"])
    parser.add_argument("--visibility", default="occluded", choices=["occluded", "clear"])
    parser.add_argument("--load", type=int, default=12)
    parser.add_argument("--seeds", default="0,1", help="comma-separated")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", help="also write the figures as JSON here")
    return parser


def seeds_of(args: argparse.Namespace) -> list[int]:
    return [int(s) for s in args.seeds.split(",")]
