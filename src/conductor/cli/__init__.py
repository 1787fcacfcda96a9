"""The ``conductor`` command line: one module per command, each registering its parser.

Every measuring command prints a table and, with ``--json FILE``, writes the same
figures as JSON. Errors the user can fix print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from conductor import __version__
from conductor.cli import (
    closedloop,
    demo,
    evaluate,
    network,
    profile,
    reproduce,
    run,
    service,
    simulate,
    train,
    view,
)
from conductor.cli.output import CliError
from conductor.core.errors import ConductorError

COMMANDS = (
    simulate, view, demo, run, train, evaluate, network, profile, reproduce, closedloop,
    service,
)  # fmt: skip
DESCRIPTION = (
    "Conductor: an edge-assisted world model for connected vehicles (simulate a locale, "
    "train and evaluate its models, run and reproduce the edge service)."
)

__all__ = ["CliError", "build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", argparse.ArgumentDefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:  # one line, exit 2, no usage dump
        sys.stderr.write(f"conductor: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="conductor", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"conductor {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for command in COMMANDS:
        command.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        result: Any = args.handler(args)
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


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
