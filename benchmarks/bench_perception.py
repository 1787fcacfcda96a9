"""Perception latency and message sizes with the shipped weights.

Prints, from one run:
* contributor encoder latency per agent (pillars → backbone → heads → compressor → codec);
* edge fusion latency (decode → decompress → warp → attention) for K = 1 … 32 agents,
  with a least-squares line ms = a + b·K and its R², three forms side by side: sparse
  (the edge's: on the carried cells only), dense streaming (whole maps, chunks of 3
  agents) and batched (all K maps at once, as in training), and the largest
  difference between the sparse and dense fused maps;
* detection-head latency (heads → decode → rotated NMS) on the fused map;
* message bytes p50 / p95 / max on locale-a and locale-b frames.

Usage: python benchmarks/bench_perception.py [--frames N] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import numpy as np
import torch

from conductor.core.provenance import write_figures
from conductor.core.threads import set_compute_threads
from conductor.perception import codec
from conductor.perception.model import WorldFusion
from conductor.sim.presets import LOCALE_A, LOCALE_B
from conductor.sim.simulator import LocaleSimulator

KS = (1, 2, 4, 8, 16, 24, 32)


def _ms(fn, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


@torch.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--json", type=str)
    args = parser.parse_args()
    set_compute_threads(2)
    model = WorldFusion.load()
    dense = WorldFusion(replace(model.config, fusion="dense"))
    dense.load_state_dict(model.state_dict())
    dense.eval()

    sizes: dict[str, list[int]] = {"locale-a": [], "locale-b": []}
    encode_ms: list[float] = []
    messages = []
    for name, cfg in (("locale-a", LOCALE_A), ("locale-b", LOCALE_B)):
        sim = LocaleSimulator(cfg, seed=100)
        for frame in sim.frames(args.frames / cfg.frame_rate):
            for scan in frame.agents:
                t0 = time.perf_counter()
                msg, _ = model.message(
                    scan.agent.agent_id, scan.agent.kind, scan.cloud, scan.agent.pose
                )
                encode_ms.append((time.perf_counter() - t0) * 1e3)
                sizes[name].append(len(msg.payload))
                if name == "locale-a":
                    messages.append(msg)
    rsu = messages[0]
    cavs = [m for m in messages if m.kind != rsu.kind]

    def batched(chosen) -> torch.Tensor:
        dec = [codec.decode(m.payload) for m in chosen]
        comp = torch.from_numpy(np.stack([d.features for d in dec]))
        mask = torch.from_numpy(np.stack([d.mask for d in dec])).float()
        psm = torch.from_numpy(np.stack([d.psm.max(axis=0) for d in dec]))
        feats = model.decompressor(comp) * mask[:, None]
        return model.fuse_maps(feats, mask, psm, [m.pose for m in chosen], chosen[0].pose)

    fusion, fusion_dense, fusion_batched = {}, {}, {}
    max_diff = 0.0
    for k in KS:
        chosen = [rsu] + [cavs[i % len(cavs)] for i in range(k - 1)]
        fusion[k] = _ms(lambda chosen=chosen: model.fuse(chosen))
        fusion_dense[k] = _ms(lambda chosen=chosen: dense.fuse(chosen))
        fusion_batched[k] = _ms(lambda chosen=chosen: batched(chosen))
        diff = (model.fuse(chosen) - dense.fuse(chosen)).abs().max()
        max_diff = max(max_diff, float(diff))
    ks = np.array(KS, float)

    def fit(times: dict[int, float]) -> tuple[float, float, float]:
        ms = np.array([times[k] for k in KS])
        slope, intercept = np.polyfit(ks, ms, 1)
        pred = intercept + slope * ks
        r2 = 1.0 - float(np.sum((ms - pred) ** 2) / np.sum((ms - ms.mean()) ** 2))
        return float(intercept), float(slope), r2

    intercept, slope, r2 = fit(fusion)
    d_intercept, d_slope, d_r2 = fit(fusion_dense)
    fused = model.fuse([rsu] + cavs[:8])
    detect_ms = _ms(lambda: model.detect(fused, rsu.pose, rsu.t_sense))

    figures = {
        "encoder_ms_median": statistics.median(encode_ms),
        "encoder_ms_p95": float(np.percentile(encode_ms, 95)),
        "fusion_ms": {str(k): fusion[k] for k in KS},
        "fusion_dense_ms": {str(k): fusion_dense[k] for k in KS},
        "fusion_batched_ms": {str(k): fusion_batched[k] for k in KS},
        "fusion_fit_ms": {"intercept": intercept, "per_agent": slope, "r2": r2},
        "fusion_dense_fit_ms": {"intercept": d_intercept, "per_agent": d_slope, "r2": d_r2},
        "sparse_vs_dense_max_abs_diff": max_diff,
        "detect_ms": detect_ms,
        "message_bytes": {
            name: {
                "p50": float(np.percentile(v, 50)),
                "p95": float(np.percentile(v, 95)),
                "max": float(np.max(v)),
            }
            for name, v in sizes.items()
        },
    }
    print(
        f"encoder per agent: median {figures['encoder_ms_median']:.1f} ms, "
        f"p95 {figures['encoder_ms_p95']:.1f} ms ({len(encode_ms)} agents)"
    )
    print("edge fusion (decode+decompress+warp+attention):")
    for k in KS:
        print(
            f"  K={k:2d}: sparse {fusion[k]:7.1f} ms   dense {fusion_dense[k]:7.1f} ms"
            f"   batched {fusion_batched[k]:7.1f} ms"
            f"   dense/sparse {fusion_dense[k] / fusion[k]:.2f}x"
        )
    print(f"  sparse fit: {intercept:.2f} ms + {slope:.2f} ms x K, R^2 = {r2:.4f}")
    print(f"  dense fit:  {d_intercept:.2f} ms + {d_slope:.2f} ms x K, R^2 = {d_r2:.4f}")
    print(f"  largest |sparse - dense| in the fused maps: {max_diff:.2e}")
    print(f"detection head + decode + NMS: {detect_ms:.1f} ms")
    for name, s in figures["message_bytes"].items():
        print(f"message bytes {name}: p50 {s['p50']:.0f}, p95 {s['p95']:.0f}, max {s['max']:.0f}")
    write_figures(args.json, figures)


if __name__ == "__main__":
    main()
