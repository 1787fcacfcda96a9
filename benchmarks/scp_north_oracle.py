"""The Oracle delay sweep on SCP with the ego coming from the north (issue #21, explored).

The built SCP has the ego come from the south, so it meets the eastbound threat 17 m
past the threat's stop line. Coming from the north, in its outer lane, it meets the
threat 6.7 m past that line: the "conflict near the threat's line" that the
signal-aware planner's decision record names as the way towards the paper's ≈ 300 ms.
This benchmark swaps that ego into the SCP scenario (same junction, threat, CAV slots
moved to the south approach's left-turn lane) and runs ``conductor closedloop sweep``
on it. Only the clear cell: the occluded cell's occluders are placed for an ego from
the south. Dev seeds by default.

    python benchmarks/scp_north_oracle.py --delays 0,250,500,750,1000,1500 --seeds 0-9
    python benchmarks/scp_north_oracle.py --s-to-stop 50 --speed 13.9   # a fast ego
"""

from __future__ import annotations

import argparse

from conductor.cli import main as conductor
from conductor.closedloop import scenarios
from conductor.closedloop.scenarios import EAST, NORTH, SCP_TRAFFIC, SOUTH, Placement


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lane", type=int, default=1, help="the ego's lane (0 inner, 1 outer)")
    ap.add_argument("--s-to-stop", type=float, default=30.0, help="ego start before its line, m")
    ap.add_argument("--speed", type=float, default=8.0, help="ego start speed, m/s")
    ap.add_argument("--delays", default="0,250,500,750,1000,1500")
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--load", default="4")
    ap.add_argument("--out", default="runs/scp-north")
    ap.add_argument("--json")
    args = ap.parse_args()

    def scp_north(visibility, load, seed):
        ego = Placement(NORTH, "straight", args.lane, args.s_to_stop, args.speed, is_cav=True)
        slots = [(EAST, "straight", lane, k) for k in range(4) for lane in (0, 1)]
        slots += [(SOUTH, "left", 0, k) for k in range(4)]
        return scenarios._crossing("scp", visibility, load, seed, ego, slots, SCP_TRAFFIC)

    scenarios.SCENARIOS["scp"] = scp_north  # this process only
    argv = ["closedloop", "sweep", "--scenario", "scp", "--visibility", "clear"]
    argv += ["--load", args.load, "--delays", args.delays, "--seeds", args.seeds]
    argv += ["--workers", "1", "--out", args.out]  # spawned workers would not see the swap
    argv += ["--json", args.json] if args.json else []
    raise SystemExit(conductor(argv))


if __name__ == "__main__":
    main()
