"""Edge step memory: peak RSS of one static-all step at 0 … 100 fused CAVs, with the
step as it runs now (inference mode) and as it ran before issue #18 (autograd on),
side by side; then RSS over 1,000 steps of a hostile message mix.

The messages are real codec payloads of the shipped grid (random compressed features
and PSMs, 768 sent cells each) from CAVs placed around the RSU. Peak RSS per step is
read from /proc (VmHWM after resetting it via /proc/self/clear_refs), so it counts
torch's allocations, which Python's tracemalloc does not see. Linux only.

Usage: python benchmarks/bench_edge_memory.py [--cavs 0,10,50,100] [--steps 1000]
       [--json FILE]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import types
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from conductor.control.cost_model import PAPER_A10
from conductor.control.policy import policy
from conductor.core.clock import FakeClock
from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.geometry import pose_matrix
from conductor.core.provenance import write_figures
from conductor.core.threads import set_compute_threads
from conductor.edge.pipeline import EdgePipeline
from conductor.eval.edge_setup import shipped_perception
from conductor.perception import codec


def _kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/self/status")


def _reset_peak() -> None:
    Path("/proc/self/clear_refs").write_text("5")


def messages(model, n_cav: int, t: float, rng: np.random.Generator) -> list[FeatureMessage]:
    cfg = model.config
    side, c = cfg.grid.out_size, cfg.net.compressed_channels
    out = []
    for k in range(n_cav + 1):
        feats = rng.normal(size=(c, side, side)).astype(np.float32)
        psm = rng.uniform(0, 1, (len(cfg.anchors.yaws), side, side)).astype(np.float32)
        payload = codec.encode(feats, psm, cfg.codec)
        if k == 0:
            out.append(FeatureMessage(0, AgentKind.RSU, t, pose_matrix(0, 0, 5.0, 0.0), payload))
        else:
            x, y = rng.uniform(-40, 40, 2)
            pose = pose_matrix(x, y, 1.8, rng.uniform(-np.pi, np.pi))
            out.append(FeatureMessage(1000 + k, AgentKind.CAV, t, pose, payload))
    return out


def pipeline(model) -> EdgePipeline:
    return EdgePipeline(
        model, None, PAPER_A10, policy("static-all"), clock=FakeClock(), timing="modelled"
    )


def step_peak_kib(model, n_cav: int, graph: bool, rng: np.random.Generator) -> tuple[int, int]:
    """(peak RSS during one step, its growth over the RSS before it), KiB. graph=True
    replays the step as before #18: no inference mode around it and fusion's own
    decorator bypassed, so autograd records the graph."""
    pipe = pipeline(model)
    msgs = messages(model, n_cav, 1.0, rng)
    run = pipe._step if graph else pipe.step
    if graph:
        undecorated = type(model).fuse_decoded.__wrapped__  # type: ignore[attr-defined]
        model.fuse_decoded = types.MethodType(undecorated, model)
    with torch.enable_grad():
        run([replace(msgs[0], t_sense=0.9)], 0.95)  # warm: first-call allocations out
        before = _kib("VmRSS")
        _reset_peak()
        result = run(msgs, 1.1)
    peak = _kib("VmHWM")
    assert result.world.k_cav == n_cav
    return peak, peak - before


def hostile_rss(model, steps: int, rng: np.random.Generator) -> list[int]:
    """RSS (KiB) every 100 steps of honest cycles mixed with hostile messages."""
    pipe = pipeline(model)
    honest = messages(model, 4, 0.0, rng)
    limits = model.config.codec_limits
    bomb_body = zlib.compress(bytes(limits.psm_bytes + 5_000_000), 9)
    bomb = codec._HEADER.pack(
        codec.MAGIC, codec.VERSION, limits.channels, limits.anchors, limits.side, limits.side,
        0, zlib.crc32(bomb_body),
    ) + bomb_body  # fmt: skip
    rss = []
    for k in range(steps):
        t = 0.1 * (k + 1)
        cycle = [replace(m, t_sense=t) for m in honest]
        spoof = 50_000 + int(rng.integers(1_000_000))
        cycle += [
            replace(honest[1], agent_id=spoof, t_sense=t, payload=bomb),
            replace(honest[0], agent_id=spoof + 1, t_sense=t),  # a false RSU
            replace(honest[2], t_sense=t + 1e6),
            replace(honest[3], agent_id=spoof + 2, t_sense=t - 5.0),
            replace(honest[4], agent_id=spoof + 3, t_sense=t, payload=honest[4].payload[:-7]),
        ]
        pipe.step(cycle, t + 0.1)
        if k % 100 == 0 or k == steps - 1:
            rss.append(_kib("VmRSS"))
    assert sum(pipe.rejected.values()) == 5 * steps
    return rss


def _one(n_cav: int, mode: str) -> tuple[int, int]:
    """One measurement in a fresh process (freed memory would hide the next one)."""
    out = subprocess.run(
        [sys.executable, __file__, "--one", f"{n_cav}:{mode}"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    peak, growth = out.stdout.split()[-2:]
    return int(peak), int(growth)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cavs", default="0,10,50,100")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--json", type=str)
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    set_compute_threads(1)
    if args.one:
        n, mode = args.one.split(":")
        peak, growth = step_peak_kib(
            shipped_perception(), int(n), mode == "before", np.random.default_rng(18)
        )
        print(peak, growth)
        return
    rows = []
    print("peak RSS of the process during one static-all step, and its growth over the")
    print("RSS before the step (MiB; each figure from a fresh process)")
    print(f"{'CAVs':>5} {'now peak':>9} {'growth':>7} {'before peak':>12} {'growth':>7}")
    for n in (int(v) for v in args.cavs.split(",")):
        now, now_growth = _one(n, "now")
        before, before_growth = _one(n, "before")
        rows.append(
            {"cavs": n, "now_peak_kib": now, "now_growth_kib": now_growth,
             "before_peak_kib": before, "before_growth_kib": before_growth}
        )  # fmt: skip
        print(
            f"{n:5d} {now / 1024:9.1f} {now_growth / 1024:7.1f} {before / 1024:12.1f} "
            f"{before_growth / 1024:7.1f}"
        )
    base = rows[0]["now_peak_kib"]
    for r in rows:
        r["now_peak_over_0_cav"] = r["now_peak_kib"] / base
    print("peak over the 0-CAV step's (now):", [round(r["now_peak_over_0_cav"], 2) for r in rows])
    rss = hostile_rss(shipped_perception(), args.steps, np.random.default_rng(18))
    print(
        f"RSS over {args.steps} hostile-mix steps: first {rss[0] / 1024:.1f} MiB, "
        f"last {rss[-1] / 1024:.1f} MiB, max {max(rss) / 1024:.1f} MiB"
    )
    write_figures(args.json, {"torch_threads": 1, "steps": rows, "hostile_rss_kib": rss})


if __name__ == "__main__":
    main()
