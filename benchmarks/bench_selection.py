"""Contributor selection cost: blind-cell greedy vs the paper's eq. 2 top-K, and the
controller's orders (one, and the 16 age-limited ones of the age-priced K search).

Both selectors get the same warped PSMs (J CAVs on the 100 × 100 RSU grid, sparse
confident blobs on a ≈ 0.01 background, as a focal-loss PSM looks) and choose K of
them; the warp itself, which both need, is left out. Prints the median time of each
and their ratio at each J. The controller's rows read the evidence once
(``BlindEvidence``) and make the whole greedy order with what each pick adds: once for
every CAV, and once per age limit (16, ages uniform in [0, 100) ms as unsynchronised
sweeps give), each order cut at K picks as the controller cuts it.

Usage: python benchmarks/bench_selection.py [--repeats N] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from conductor.control.message_age import age_caps
from conductor.control.selection import (
    BlindEvidence,
    occlusion_scores,
    rsu_blind_cells,
    select_blind_greedy,
    select_top,
)
from conductor.core.provenance import write_figures

CAVS = (4, 8, 16, 31)
K = 12
GRID = 100


def psms(j: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(J, H, W) CAV maps and the (H, W) RSU map: background ≈ 0.01, 3 × 3 blobs."""
    maps = np.full((j + 1, GRID, GRID), 0.01, np.float32)
    for m in maps:
        for _ in range(40):
            r, c = rng.integers(1, GRID - 1, 2)
            m[r - 1 : r + 2, c - 1 : c + 2] = rng.uniform(0.2, 0.95)
    return maps[1:], maps[0]


def blind_greedy(cav: np.ndarray, rsu: np.ndarray, ok: np.ndarray, k: int) -> np.ndarray:
    return select_blind_greedy(cav, rsu_blind_cells(rsu), ok, k)


def eq2_top_k(cav: np.ndarray, rsu: np.ndarray, ok: np.ndarray, k: int) -> np.ndarray:
    return select_top(occlusion_scores(cav, rsu), ok, k)


def one_order(cav: np.ndarray, rsu: np.ndarray, ok: np.ndarray, k: int) -> object:
    blind = rsu_blind_cells(rsu)
    return BlindEvidence.build(cav, blind, ok).contributions(ok)


def age_limited_orders(
    cav: np.ndarray, rsu: np.ndarray, ok: np.ndarray, k: int, ages: np.ndarray
) -> object:
    blind = rsu_blind_cells(rsu)
    evidence = BlindEvidence.build(cav, blind, ok)
    return [evidence.contributions(ok & (ages <= c), k) for c in age_caps(ages, 130.0, 16)]


def median_ms(fn, args: tuple, repeats: int) -> float:
    fn(*args)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--json", type=str)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    for j in CAVS:
        cav, rsu = psms(j, rng)
        ok = np.ones(j, bool)
        k = min(K, j)
        blind = median_ms(blind_greedy, (cav, rsu, ok, k), args.repeats)
        eq2 = median_ms(eq2_top_k, (cav, rsu, ok, k), args.repeats)
        order = median_ms(one_order, (cav, rsu, ok, k), args.repeats)
        ages = rng.uniform(0.0, 100.0, j)
        limited = median_ms(age_limited_orders, (cav, rsu, ok, k, ages), args.repeats)
        rows.append(
            {
                "cavs": j,
                "k": k,
                "blind_greedy_ms": blind,
                "eq2_top_k_ms": eq2,
                "controller_order_ms": order,
                "age_limited_orders_ms": limited,
            }
        )
        print(
            f"{j:3d} CAVs, K {k:2d}: blind-cell greedy {blind:6.3f} ms  "
            f"eq. 2 top-K {eq2:6.3f} ms  ratio {blind / eq2:4.2f}x  |  controller's order "
            f"{order:6.3f} ms, 16 age-limited orders {limited:6.3f} ms ({limited / order:4.2f}x)"
        )
    figures = {"rows": rows}
    write_figures(args.json, figures)


if __name__ == "__main__":
    main()
