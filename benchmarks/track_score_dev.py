"""Choose the closed-loop planner's track-confidence cut on dev runs (issue #21).

Runs closed-loop cells on the dev seeds (0–9; the report seeds are 100–109) with the
planner's cut ``--min-track-score`` (none: every track), and records every world model
the edge delivers: each track's confidence (``Tracks.scores``) and whether a
ground-truth object's centre lies within 2 m of it at the world model's represent time
(real; the detection metric's centre match) or none does (a phantom), and which tracks
are the scenario's threat. The planner's cut does not change what is recorded, only
what the ego acts on. It then prints each run's outcome and, for each
candidate cut, the share of phantom and of real track-updates it would leave out, how
many threat track-updates it would leave out, and by how long it would delay the
first delivered world model that holds the threat (the tick the planner can first
brake for it) on each run.

    python benchmarks/track_score_dev.py [--scenario scp,ltap] [--visibility occluded]
        [--load 4] [--methods static,joint] [--seeds 0-9] [--min-track-score none]
        [--workers 2] [--json F]

decisions/2026-12-25-track-confidence.md records the choice.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from conductor.cli.options import int_list
from conductor.core.provenance import write_figures
from conductor.core.workers import init_worker, process_pool

CUTS = (0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
MATCH_M = 2.0  # centre to centre: the detection metric's centre match


@dataclass
class Recorder:
    """A world-model source that keeps, for each world model it passes on, each
    track's confidence and what it is in the ground truth (composition: it wraps the
    method's own source)."""

    inner: Any
    threat_id: int = -1
    rows: list[tuple[float, float, int]] = field(default_factory=list)  # t, score, kind

    @property
    def period_s(self) -> float:
        return self.inner.period_s

    def own_detections(self):
        return self.inner.own_detections()

    def publish(self, sim, t: float, ego_id: int):
        if self.threat_id < 0:  # the runner spawns the threat as the scripted vehicle
            scripted = [v.id for v in sim.traffic.vehicles if v.control == "scripted"]
            self.threat_id = scripted[0] if scripted else -1
        out = self.inner.publish(sim, t, ego_id)
        if out is None:
            return None
        tracks = out[0].tracks
        if len(tracks) and len(tracks.scores) == len(tracks):
            objects = sim.objects()  # the sense time: the ideal world senses on the tick
            others = objects.ids != ego_id
            centres, ids = objects.boxes[others, :2], objects.ids[others]
            mine = objects.boxes[~others, :2]
            ego_xy = mine[0] if len(mine) else np.full(2, np.inf)
            for xy, score in zip(tracks.boxes[:, :2], tracks.scores, strict=True):
                near = np.hypot(*(centres - xy).T) < MATCH_M
                if (near & (ids == self.threat_id)).any():
                    kind = 2  # the threat
                elif near.any():
                    kind = 1  # real
                else:
                    kind = 0  # a phantom: within no object's match radius
                if kind == 0 and np.hypot(*(xy - ego_xy)) < 3.0:
                    continue  # the ego itself, seen late (the planner leaves it out)
                self.rows.append((float(out[1]), float(score), kind))
        return out


def run_one(task: tuple[str, str, int, int, str, float | None]) -> dict[str, Any]:
    from conductor.closedloop.methods import make_source
    from conductor.closedloop.metrics import summary
    from conductor.closedloop.planner import planner_config
    from conductor.closedloop.runner import run
    from conductor.closedloop.scenarios import build
    from conductor.closedloop.sensing import shipped_encoder

    name, visibility, load, seed, method, cut = task
    scenario = build(name, visibility, load, seed, "ideal")
    encoder = shipped_encoder(scenario, "auto", "bilinear", False, "on")
    source = Recorder(make_source(method, scenario, encoder=encoder))
    planner = replace(planner_config("signal-aware-cv"), min_track_score=cut)
    result = run(scenario, source, method, planner)
    return {"task": list(task), "summary": summary(result), "rows": source.rows}


def tabulate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    rows = np.array([r for run in runs for r in run["rows"]], float).reshape(-1, 3)
    score, kind = rows[:, 1], rows[:, 2].astype(int)
    out: dict[str, Any] = {
        "track_updates": {"phantom": int((kind == 0).sum()), "real": int((kind == 1).sum()),
                          "threat": int((kind == 2).sum())},
        "score_quantiles": {
            name: np.quantile(score[kind == k], [0.05, 0.25, 0.5, 0.75, 0.95]).round(3).tolist()
            for k, name in ((0, "phantom"), (1, "real"), (2, "threat"))
            if (kind == k).any()
        },
        "cuts": [],
    }  # fmt: skip
    phantom = score[kind == 0]
    for cut in CUTS:
        delays = []
        for run in runs:
            r = np.array(run["rows"], float).reshape(-1, 3)
            threat = r[r[:, 2] == 2]
            if not len(threat):
                continue
            first = threat[:, 0].min()
            kept = threat[threat[:, 1] >= cut]
            delays.append((kept[:, 0].min() if len(kept) else np.inf) - first)
        out["cuts"].append(
            {
                "cut": cut,
                "phantom_dropped": float(np.mean(phantom < cut)) if len(phantom) else None,
                "real_dropped": float(np.mean(score[kind == 1] < cut)),
                "threat_dropped": int(((kind == 2) & (score < cut)).sum()),
                "threat_first_delay_max_s": float(max(delays)) if delays else None,
                "threat_first_delayed_runs": int(sum(d > 1e-9 for d in delays)),
            }
        )  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="scp,ltap")
    ap.add_argument("--visibility", default="occluded")
    ap.add_argument("--load", type=int, default=4)
    ap.add_argument("--methods", default="static,joint")
    ap.add_argument("--seeds", type=int_list, default=list(range(10)))
    ap.add_argument("--min-track-score", default="none", help="the planner's cut, or none")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    cut = None if args.min_track_score == "none" else float(args.min_track_score)
    tasks = [
        (sc, args.visibility, args.load, seed, m, cut)
        for sc in args.scenario.split(",")
        for m in args.methods.split(",")
        for seed in args.seeds
    ]
    if args.workers == 1:
        init_worker(1)
        runs = [run_one(t) for t in tasks]
    else:
        with process_pool(args.workers, 1) as pool:
            runs = list(pool.map(run_one, tasks))
    for run in runs:
        s = run["summary"]
        print(f"{' '.join(map(str, run['task']))}: success {s['success']}")
    table = tabulate(runs)
    print("score quantiles (5/25/50/75/95 %):", table["score_quantiles"])
    print(f"{'cut':>5} {'phantom out':>11} {'real out':>9} {'threat out':>10} "
          f"{'delay max':>9} {'delayed runs':>12}")  # fmt: skip
    for c in table["cuts"]:
        ph = "-" if c["phantom_dropped"] is None else f"{c['phantom_dropped']:.3f}"
        dmax = c["threat_first_delay_max_s"]
        print(
            f"{c['cut']:>5.2f} {ph:>11} {c['real_dropped']:>9.3f} {c['threat_dropped']:>10d} "
            f"{'-' if dmax is None else f'{dmax:.2f}':>9} {c['threat_first_delayed_runs']:>12d}"
        )
    if args.json:
        meta = {"tasks": [list(t) for t in tasks], "match_m": MATCH_M, "min_track_score": cut}
        write_figures(
            args.json,
            {"meta": meta, **table, "runs": [{**r, "rows": len(r["rows"])} for r in runs]},
        )


if __name__ == "__main__":
    main()
