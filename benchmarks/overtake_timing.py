"""Is there a blind-overtake timing an informed ego passes and a blind one does not?
(issue #21; dev seeds only)

The overtake scenario times the oncoming car to reach the meeting point within ±0.5 s
of the ego's free-run arrival. With the broken-down truck (until 2026-12-21) an Oracle
ego there avoided it but stopped behind the truck and failed the speed criterion;
behind the slow truck it follows and passes once the car has gone by (dev seeds 0–2:
shifts −2 … +1 s all pass at Δ ≤ 0.3 s, and Δ = 5 s collides). This shifts the car's arrival by each
``--shifts`` value (s, negative: earlier) and runs the Oracle at each ``--delays``
value on each seed. A timing the scenario wants has the Oracle at small Δ succeed and
the nearly blind Oracle (Δ = 5 s) collide.

    python benchmarks/overtake_timing.py --shifts -1,-0.75,-0.5,-0.25,0 --seeds 0,1,2
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from conductor.closedloop.metrics import summary
from conductor.closedloop.runner import OracleSource, run
from conductor.closedloop.scenarios import overtake


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shifts", type=_floats, default=_floats("-1,-0.75,-0.5,-0.25,0,1"))
    ap.add_argument("--delays", type=_floats, default=_floats("0,0.3,5"), help="Oracle Δ, s")
    ap.add_argument("--seeds", default="0,1,2", help="dev seeds")
    ap.add_argument("--visibility", choices=("clear", "occluded"), default="clear")
    ap.add_argument("--load", type=int, default=4)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rows = []
    print(f"{'shift s':>7} {'seed':>4} " + " ".join(f"{f'Δ {d:g} s':>16}" for d in args.delays))
    for shift in args.shifts:
        for seed in (int(s) for s in args.seeds.split(",")):
            sc = overtake(args.visibility, args.load, seed)
            sc = replace(sc, threat_offset_s=sc.threat_offset_s + shift)
            cells = []
            for delay in args.delays:
                s = summary(run(sc, OracleSource(delay), "oracle"))
                rows.append({"shift_s": shift, "seed": seed, "delay_s": delay} | s)
                flag = "ok" if s["success"] else ("crash" if s["collision"] else "slow")
                cells.append(f"{flag} {s['mean_speed']:.1f}/{s['reference_speed']:.1f}")
            print(f"{shift:7.2f} {seed:4d} " + " ".join(f"{c:>16}" for c in cells), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1, default=str))


if __name__ == "__main__":
    main()
