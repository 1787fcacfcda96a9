"""The ``conductor`` command line.

Every measuring command prints a table and, with ``--json FILE``, writes the same
figures as JSON. Errors the user can fix print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from conductor import __version__
from conductor.core.errors import ConductorError


class CliError(ConductorError):
    """A bad command-line value."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        sys.stderr.write(f"conductor: error: {message}\n")
        raise SystemExit(2)


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if value < 0 or value != value:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _unit_interval(text: str) -> float:
    value = _non_negative(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"must be within [0, 1], got {text}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="conductor", description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--version", action="version", version=f"conductor {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate", help="simulate a locale; print stats and/or record frames")
    sim.add_argument("--preset", default="locale-a", help="locale-a, locale-b or sweep")
    sim.add_argument("--seconds", type=_non_negative, default=3.0, help="scene seconds to simulate")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--out", type=Path, help="record frames to this folder")
    sim.add_argument("--stats", action="store_true", help="print connectivity/occlusion stats")
    sim.add_argument("--json", type=Path, help="write the stats as JSON to this file")
    sim.add_argument("--locales", type=_positive_int, default=None, help="sweep: locale count")
    sim.add_argument(
        "--lidar",
        default="all",
        help="'all' scans every cooperating agent; 'rsu' only the RSU (faster stats)",
    )
    sim.add_argument("--config", type=Path, help="TOML file overriding the preset's fields")

    view = sub.add_parser("view", help="draw a recorded frame as a bird's-eye-view PNG")
    view.add_argument("folder", type=Path)
    view.add_argument("--frame", type=int, default=0)
    view.add_argument("--out", type=Path, default=Path("bev.png"))
    view.add_argument("--extent", type=_non_negative, default=80.0, help="half width, metres")

    train = sub.add_parser("train", help="train a model on simulator data")
    train.add_argument("what", help="perception or prediction")
    train.add_argument("--minutes", type=_non_negative, default=60.0, help="time budget")
    train.add_argument("--steps", type=_positive_int, default=1_000_000)
    train.add_argument(
        "--calibrate-only",
        action="store_true",
        help="perception: only choose the fusion's confidence weight β of --out (or the "
        "shipped weights) on the calibration seeds",
    )
    train.add_argument("--data", type=Path, default=Path("data/perception"))
    train.add_argument("--data-scale", type=_non_negative, default=1.0)
    train.add_argument("--out", type=Path, help="weights file (default: the shipped one)")
    train.add_argument("--threads", type=_positive_int, default=2)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--json", type=Path)

    ev = sub.add_parser("eval", help="evaluate a stage on held-out simulator data")
    ev.add_argument("what", help="detection, tracking or prediction")
    ev.add_argument("--preset", help="detection: locale-b (default); tracking: locale-a")
    ev.add_argument("--seeds", help="comma-separated traffic seeds (default: held-out 100,101,102)")
    ev.add_argument("--seconds", type=_non_negative, help="per seed (3 detection, 20 tracking)")
    ev.add_argument("--k", type=_positive_int, default=4, help="CAVs of the random-K setting")
    ev.add_argument(
        "--precision",
        type=_unit_interval,
        default=0.9,
        help="detection: the precision at which recalls are also compared (default 0.9)",
    )
    ev.add_argument("--weights", type=Path)
    ev.add_argument("--threads", type=_positive_int, default=2)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--json", type=Path)

    net = sub.add_parser("network", help="the uplink/downlink model: show or re-calibrate")
    net.add_argument("action", help="table or calibrate")
    net.add_argument("--table", type=Path, help="a delay-table CSV to show instead of the default")
    net.add_argument("--backend", default="ns3", help="calibrate: ns3 (optional extra)")
    net.add_argument("--n", default="4,8,12,16,20,24,28,32", help="calibrate: uplink counts")
    net.add_argument("--payload", type=_non_negative, default=16896.0, help="calibrate: bytes")
    net.add_argument("--rb", type=_positive_int, default=50, help="calibrate: LTE resource blocks")
    net.add_argument("--sim-seconds", type=_non_negative, default=2.0)
    net.add_argument("--seed", type=int, default=1)
    net.add_argument("--out", type=Path, help="calibrate: write the table CSV here")
    net.add_argument("--json", type=Path)

    runp = sub.add_parser("run", help="run the edge service over a simulated locale")
    runp.add_argument("--preset", default="locale-a")
    runp.add_argument("--policy", default="joint")
    runp.add_argument("--seconds", type=_non_negative, default=10.0)
    runp.add_argument("--seed", type=int, default=100)
    runp.add_argument("--profile", default="paper-a10", help="paper-a10 or a profile file")
    runp.add_argument("--deadline", type=_non_negative, default=130.0, help="D, ms")
    runp.add_argument("--log", type=Path, help="per-update CSV (default runs/...csv)")
    runp.add_argument("--recording", type=Path, help="replay a recorded folder instead")
    runp.add_argument("--threads", type=_positive_int, default=2)
    runp.add_argument("--json", type=Path)

    prof = sub.add_parser("profile", help="fit the edge cost model on this machine")
    prof.add_argument("--preset", default="locale-a")
    prof.add_argument("--frames", type=_positive_int, default=3)
    prof.add_argument("--seed", type=int, default=100)
    prof.add_argument("--out", type=Path, help="profile file (default profiles/local.json)")
    prof.add_argument("--threads", type=_positive_int, default=2)
    prof.add_argument("--json", type=Path)

    rep = sub.add_parser("reproduce", help="regenerate the paper's evaluation as a report")
    rep.add_argument(
        "--quick",
        action="store_true",
        help="the quick size (about 14 min from scratch on 2 cores)",
    )
    rep.add_argument(
        "--profile",
        default="paper-a10",
        help="paper-a10, local (profiles/local.json; profiled first if missing) or a file",
    )
    rep.add_argument("--out", type=Path, default=Path("report"))
    rep.add_argument("--only", help="comma-separated experiment names (default: all)")
    rep.add_argument("--workers", type=_positive_int, default=2, help="worker processes")
    rep.add_argument("--threads", type=_positive_int, default=1, help="torch threads per worker")
    rep.add_argument("--cache", type=Path, help="keep encoded scenarios here between runs")
    rep.add_argument("--json", type=Path)

    demo = sub.add_parser("demo", help="the main job on the built-in simulator")
    demo.add_argument("--out", type=Path, default=Path("demo-out"))
    demo.add_argument("--seconds", type=_non_negative, default=3.0)
    demo.add_argument("--seed", type=int, default=100)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "eval":  # defaults that depend on what is evaluated
        if args.preset is None:
            args.preset = "locale-a" if args.what == "tracking" else "locale-b"
        if args.seconds is None:
            args.seconds = {"tracking": 20.0, "prediction": 60.0}.get(args.what, 3.0)
    from conductor import commands

    handlers = {
        "simulate": commands.simulate,
        "view": commands.view,
        "demo": commands.demo,
        "train": commands.train,
        "eval": commands.evaluate,
        "network": commands.network,
        "run": commands.run,
        "profile": commands.profile_command,
        "reproduce": commands.reproduce,
    }
    try:
        result: Any = handlers[args.command](args)
    except ConductorError as exc:
        sys.stderr.write(f"conductor: error: {exc}\n")
        return 2
    except OSError as exc:
        where = f" {exc.filename}" if exc.filename else ""
        sys.stderr.write(f"conductor: error:{where} {exc.strerror or exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("conductor: interrupted\n")
        return 130
    return int(result or 0)


def write_json(path: Path, payload: dict[str, Any]) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(payload, indent=2) + "\n")
    except OSError as exc:
        raise CliError(f"cannot write {path}: {exc.strerror}") from exc


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
