"""Does the planner's obstacle memory make it brake for tracks below its confidence cut?

``closedloop.obstacles.ObstacleMemory`` keeps an edge obstacle whose track left the
world model on its last forecast for a while. A track can also leave the planner's
view by falling below ``PlannerConfig.min_track_score`` while the world model still
holds it, and the memory then recalls it as if it had vanished. This probe runs
closed-loop cells and counts, per run:

- the ticks on which the memory recalled a track that the held world model still
  holds below the cut;
- the brakes, and how many of them were for such a recalled track.

The counts are read by wrapping the runner's own functions (nothing in the run
changes).

    python benchmarks/memory_recall_probe.py [--scenario scp] [--visibility clear]
        [--load 12] [--methods joint,static] [--seeds 0,1,2] [--json FILE]

Dev seeds by default (closed-loop dev set 0-9).
"""

from __future__ import annotations

import argparse
from typing import Any

import conductor.closedloop.obstacles as obstacles
import conductor.closedloop.runner as runner
from conductor.closedloop.methods import make_source
from conductor.closedloop.metrics import summary
from conductor.closedloop.planner import DEFAULT_PLANNER, Planner, planner_config
from conductor.closedloop.scenarios import build
from conductor.closedloop.sensing import shipped_encoder
from conductor.core.provenance import write_figures
from conductor.core.threads import set_compute_threads

COUNTS = ("ticks", "recalled_under_cut", "brakes", "brakes_for_under_cut")


class Probe:
    """Wraps the runner's track reading, the memory's recall and the planner's decision
    to count what the memory recalled from below the cut."""

    def __init__(self) -> None:
        self.counts = dict.fromkeys(COUNTS, 0)
        self._under_cut: set[int] = set()
        self._recalled: set[int] = set()
        read, recall, decide = (
            runner.from_world_model,
            obstacles.ObstacleMemory.recall,
            Planner.decide,
        )
        probe = self

        def reading(wm, exclude=None, self_pose=None, self_size=(4.6, 1.9), min_score=None):
            t = wm.tracks
            probe._under_cut = set()
            if min_score is not None and len(t.scores) == len(t.ids):
                low = t.ids[t.scores < min_score]
                probe._under_cut = {int(i) for i in low}
            return read(wm, exclude, self_pose, self_size, min_score)

        def recalling(memory, current, t_now):
            out = recall(memory, current, t_now)
            here = {ob.track_id for ob in current}
            probe._recalled = {
                ob.track_id
                for ob in out
                if ob.track_id not in here and ob.track_id in probe._under_cut
            }
            probe.counts["ticks"] += 1
            probe.counts["recalled_under_cut"] += bool(probe._recalled)
            return out

        def deciding(planner, t, state, obs):
            decision = decide(planner, t, state, obs)
            if decision.brake and decision.conflict is not None:
                probe.counts["brakes"] += 1
                probe.counts["brakes_for_under_cut"] += (
                    decision.conflict.track_id in probe._recalled
                )
            return decision

        runner.from_world_model = reading  # type: ignore[assignment]
        obstacles.ObstacleMemory.recall = recalling  # type: ignore[method-assign]
        Planner.decide = deciding  # type: ignore[method-assign]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenario", default="scp")
    parser.add_argument("--visibility", default="clear")
    parser.add_argument("--load", type=int, default=12)
    parser.add_argument("--methods", default="joint,static")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--planner", default=DEFAULT_PLANNER)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", help="also write the figures as JSON here")
    args = parser.parse_args()
    set_compute_threads(args.threads)
    probe = Probe()
    runs: list[dict[str, Any]] = []
    for seed in (int(s) for s in args.seeds.split(",")):
        scenario = build(args.scenario, args.visibility, args.load, seed, "ideal")
        encoder = shipped_encoder(scenario)
        for method in args.methods.split(","):
            before = dict(probe.counts)
            source = make_source(method, scenario, encoder=encoder)
            result = summary(runner.run(scenario, source, method, planner_config(args.planner)))
            row = {"seed": seed, "method": method, "success": bool(result["success"])}
            row.update({k: probe.counts[k] - before[k] for k in COUNTS})
            runs.append(row)
            print(row, flush=True)
    total = {k: sum(r[k] for r in runs) for k in COUNTS}
    print("total", total)
    cell = f"{args.scenario} {args.visibility}-{args.load}"
    write_figures(args.json, {"cell": cell, "planner": args.planner, "runs": runs, **total})


if __name__ == "__main__":
    main()
