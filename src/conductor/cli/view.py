"""``conductor view``: draw a recorded frame as a bird's-eye-view PNG."""

from __future__ import annotations

import argparse
from pathlib import Path

from conductor.cli.options import image_path, non_negative, non_negative_int
from conductor.cli.output import console


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="draw a recorded frame as a bird's-eye-view PNG")
    p.add_argument("folder", type=Path, help="a folder written by simulate --out")
    p.add_argument("--frame", type=non_negative_int, default=0, help="frame index")
    p.add_argument("--out", type=image_path, default=Path("bev.png"), help="picture to write")
    p.add_argument("--extent", type=non_negative, default=80.0, help="half width, metres")
    p.set_defaults(handler=view)


def view(args: argparse.Namespace) -> int:
    from conductor.sim.bev_view import render_bev
    from conductor.sim.recording import Recording

    recording = Recording(args.folder)
    frame = recording.frame(args.frame)
    path = render_bev(frame, recording.locale, args.out, extent=args.extent)
    console.print(f"wrote {path}")
    return 0
