"""Perception latency and message sizes with the shipped weights.

Prints, from one run:
* contributor encoder latency per agent (pillars → backbone → heads → compressor → codec);
* edge fusion latency (decode → decompress → warp → attention) for K = 1 … 32 agents,
  with a least-squares line ms = a + b·K and its R², streaming (the edge's, chunks of
  3 agents) and batched (all K maps at once, as in training) side by side;
* detection-head latency (heads → decode → rotated NMS) on the fused map;
* message bytes p50 / p95 / max on locale-a and locale-b frames.

Usage: python benchmarks/bench_perception.py [--frames N] [--json FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from conductor.core.provenance import write_figures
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
    torch.set_num_threads(2)
    model = WorldFusion.load()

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

    fusion, fusion_batched = {}, {}
    for k in KS:
        chosen = [rsu] + [cavs[i % len(cavs)] for i in range(k - 1)]
        fusion[k] = _ms(lambda chosen=chosen: model.fuse(chosen))
        fusion_batched[k] = _ms(lambda chosen=chosen: batched(chosen))
    ks = np.array(KS, float)
    ms = np.array([fusion[k] for k in KS])
    slope, intercept = np.polyfit(ks, ms, 1)
    pred = intercept + slope * ks
    r2 = 1.0 - float(np.sum((ms - pred) ** 2) / np.sum((ms - ms.mean()) ** 2))
    fused = model.fuse([rsu] + cavs[:8])
    detect_ms = _ms(lambda: model.detect(fused, rsu.pose, rsu.t_sense))

    figures = {
        "encoder_ms_median": statistics.median(encode_ms),
        "encoder_ms_p95": float(np.percentile(encode_ms, 95)),
        "fusion_ms": {str(k): fusion[k] for k in KS},
        "fusion_batched_ms": {str(k): fusion_batched[k] for k in KS},
        "fusion_fit_ms": {"intercept": float(intercept), "per_agent": float(slope), "r2": r2},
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
            f"  K={k:2d}: streaming {fusion[k]:7.1f} ms ({fusion[k] / fusion[1]:.1f}x K=1)"
            f"   batched {fusion_batched[k]:7.1f} ms"
            f"   batched/streaming {fusion_batched[k] / fusion[k]:.2f}x"
        )
    print(f"  fit: {intercept:.1f} ms + {slope:.2f} ms x K, R^2 = {r2:.4f}")
    print(f"detection head + decode + NMS: {detect_ms:.1f} ms")
    for name, s in figures["message_bytes"].items():
        print(f"message bytes {name}: p50 {s['p50']:.0f}, p95 {s['p95']:.0f}, max {s['max']:.0f}")
    write_figures(args.json, figures)


if __name__ == "__main__":
    main()
