"""``conductor network table|calibrate``: the uplink/downlink model, shown or re-calibrated."""

from __future__ import annotations

import argparse
from pathlib import Path

from conductor.cli.options import add_json, non_negative, positive_int, seed_value
from conductor.cli.output import console, figure_table, int_list, write_json

MULTICAST_NOTE = (
    "downlink multicast (NR-MBS, analytical): 9 ms mean, 10.5 ms p95 for any "
    "number of recipients; pessimistic variants 20 and 40 ms"
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("network", help="the uplink/downlink model: show or re-calibrate")
    p.add_argument("action", choices=("table", "calibrate"), help="show, or re-run ns-3")
    p.add_argument("--table", type=Path, help="table: a delay-table CSV instead of the default")
    p.add_argument("--backend", choices=("ns3",), default="ns3", help="calibrate: simulator")
    p.add_argument("--n", default="4,8,12,16,20,24,28,32", help="calibrate: uplink counts")
    p.add_argument("--payload", type=non_negative, default=16896.0, help="calibrate: bytes")
    p.add_argument("--rb", type=positive_int, default=50, help="calibrate: LTE resource blocks")
    p.add_argument(
        "--sim-seconds", type=non_negative, default=2.0, help="calibrate: simulated seconds"
    )
    p.add_argument("--seed", type=seed_value, default=1, help="calibrate: ns-3 run seed")
    p.add_argument("--out", type=Path, help="calibrate: write the table CSV here")
    add_json(p)
    p.set_defaults(handler=network)


def _show(title: str, table) -> None:
    rows = [
        [
            f"{n:g}",
            f"{pay:g}",
            f"{table.mean[i, j]:.2f}",
            f"{table.p95[i, j]:.2f}",
            f"{table.prr[i, j]:.3f}",
        ]
        for i, n in enumerate(table.n)
        for j, pay in enumerate(table.payload)
    ]
    cols = ["N", "payload B", "mean ms", "p95 ms", "PRR"]
    console.print(figure_table(f"{title}: {table.source}", cols, rows))
    console.print(table.provenance, style="dim")


def network(args: argparse.Namespace) -> int:
    from conductor.network.delay_table import format_table, load_table, packaged_table

    if args.action == "table":
        uplink = load_table(args.table) if args.table else packaged_table("uplink_default")
        unicast = packaged_table("downlink_unicast")
        _show("uplink", uplink)
        _show("downlink unicast (counterfactual)", unicast)
        console.print(MULTICAST_NOTE, style="dim")
        if args.json:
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
    from conductor.network.ns3_calibration import calibrate

    table = calibrate(
        n_values=int_list(args.n, "--n"),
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
    if args.json:
        write_json(
            args.json,
            {"command": "network calibrate", "source": table.source, "csv": text},
        )
    return 0
