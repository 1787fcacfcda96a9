"""How often the next delivery's non-edge tail passes D_t's estimate of it, by sample size.

D_t holds back q99(AoI − edge compute − message age) of recent deliveries
(``control.deadline``). With few deliveries in, the sample q99 is about their maximum,
which the next delivery passes one time in (n + 1). This benchmark measures that on
the non-edge terms of real runs: it pools the per-update non-edge AoI (uplink +
skew of the RSU-only update + serialize + downlink + deserialize + consume lag + drop
penalty) of the RSU-only cells of dev scenarios, then, for each sample size n, draws
n + 1 deliveries from the pool many times and counts how often the last passes each
rule's estimate from the first n:

* ``empirical``: the sample q99 alone (``DeadlineConfig.small_sample``'s default);
* ``prediction``: at least the one-sided normal prediction bound at 0.99 until the
  window of 50 has filled.

Dev scenarios only (locale-a, locale-b, traffic seeds 600–601, realistic world):

    python benchmarks/deadline_small_sample.py --json runs/small-sample.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from conductor.control.deadline import DeadlineConfig, NetworkDeadline
from conductor.eval.experiments.cells import CellSpec, Scenario, encode_scenario, run_cell


def exceedance(pool: np.ndarray, n: int, rule: str, trials: int, rng) -> tuple[float, float]:
    """P(next > estimate) and the mean estimate, for ``rule`` after ``n`` deliveries."""
    passed, estimates = 0, []
    cfg = DeadlineConfig(small_sample=rule, min_samples=min(5, n))
    for _ in range(trials):
        draws = rng.choice(pool, size=n + 1, replace=True)
        d = NetworkDeadline(cfg)
        for x in draws[:n]:
            d.observe(aoi_ms=float(x), edge_ms=0.0)
        tail = d.network_p95_ms
        estimates.append(tail)
        passed += draws[n] > tail
    return passed / trials, float(np.mean(estimates))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="locale-a,locale-b")
    ap.add_argument("--seeds", default="600,601")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--world", default="realistic", choices=("ideal", "realistic"))
    ap.add_argument("--sizes", default="5,8,12,20,30,49")
    ap.add_argument("--trials", type=int, default=4000)
    ap.add_argument("--cache", type=Path, default=Path("data/exp-cache"))
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    pools = {}
    for name in args.presets.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            sc = Scenario(name, seed, int(round(args.seconds * 10)), world=args.world)
            frames = encode_scenario(sc, args.cache)
            rows = run_cell(CellSpec(sc, "occlusion-aware", 0, "paper-a10"), args.cache, frames)
            tail = np.array([r.aoi_ms - r.edge_ms for r in rows.rows], float)
            pools[f"{name}-s{seed}"] = tail[np.isfinite(tail)]
    rng = np.random.default_rng(0)
    sizes = [int(s) for s in args.sizes.split(",")]
    out: dict[str, dict] = {}
    print(f"{'scenario':>14} {'n':>3} {'P(pass) empirical':>18} {'prediction':>10} "
          f"{'mean estimate, ms':>18} {'prediction':>10}  (true q99)")  # fmt: skip
    for key, pool in pools.items():
        out[key] = {"q99_ms": float(np.quantile(pool, 0.99)), "deliveries": len(pool)}
        for n in sizes:
            emp, emp_mean = exceedance(pool, n, "empirical", args.trials, rng)
            pre, pre_mean = exceedance(pool, n, "prediction", args.trials, rng)
            out[key][str(n)] = {
                "empirical": {"pass_rate": emp, "mean_ms": emp_mean},
                "prediction": {"pass_rate": pre, "mean_ms": pre_mean},
            }
            print(
                f"{key:>14} {n:3d} {emp:18.3f} {pre:10.3f} {emp_mean:18.1f} {pre_mean:10.1f}"
                f"  ({out[key]['q99_ms']:.1f})"
            )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
