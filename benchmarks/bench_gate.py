"""What authentication costs: the edge's gate and the contributor's seal, HMAC-SHA256
against Ed25519, measured side by side in one run (issue #22).

Per scheme and message size (a full feature message, ~20 KB, and a selective-uplink
PSM-only message, ~1 KB): the time to seal one frame (the contributor), to pass one
honest frame through the gate, and to refuse one forged frame (a flipped tag bit: the
whole check runs, so this is what a key holder's flood of bad tags costs the edge;
frames with an unknown key id are refused before any cryptography), and to refuse
one valid frame over the agent's rate (the ×10 overload: its tag is checked before
its bucket, so that nobody can drain another agent's bucket).

    python benchmarks/bench_gate.py [--repeats 2000] [--json runs/bench_gate.json]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.provenance import write_figures
from conductor.service.envelope import Gate, GateConfig, Rejected, seal
from conductor.service.keys import SCHEMES, AgentKey, Keyring

SIZES = {"features (20 KB)": 20_000, "PSM only (1 KB)": 900}


def _per_frame_us(fn, repeats: int) -> float:
    """Median over 5 rounds of the mean time per call, µs."""
    rounds = []
    for _ in range(5):
        t0 = time.perf_counter()
        for i in range(repeats):
            fn(i)
        rounds.append((time.perf_counter() - t0) / repeats * 1e6)
    return float(np.median(rounds))


def measure(scheme: str, payload_bytes: int, repeats: int) -> dict[str, float]:
    key = AgentKey.generate(1000, scheme)  # type: ignore[arg-type]
    now = 1_800_000_000.0
    msg = FeatureMessage(1000, AgentKind.CAV, now, np.eye(4), bytes(payload_bytes))
    # no rate limit: the gate's cryptography, not its token bucket, is measured
    open_rate = GateConfig(rate_hz=1e9, burst=1e9)
    frames = [seal(key, msg, i + 1) for i in range(repeats)]
    gate = Gate(Keyring((key,)), open_rate)
    seq = iter(range(10**9))

    def honest(i: int) -> None:
        gate._sequence.pop(1000, None)  # the same frames again each round
        gate.check(frames[i], now)

    forged = [f[:-1] + bytes([f[-1] ^ 1]) for f in frames]

    def refuse(i: int) -> None:
        try:
            gate.check(forged[i], now)
        except Rejected:
            return
        raise AssertionError("a forged frame passed")

    limited = Gate(Keyring((key,)), GateConfig(rate_hz=1e-9, burst=1.0))
    limited.check(frames[0], now)  # the one token is spent

    def over_rate(i: int) -> None:
        try:
            limited.check(frames[i + 1], now)
        except Rejected as exc:
            if exc.reason == "rate_limited":
                return
        raise AssertionError("a frame over the rate passed")

    return {
        "seal_us": _per_frame_us(lambda i: seal(key, msg, next(seq)), repeats),
        "accept_us": _per_frame_us(honest, repeats),
        "refuse_forged_us": _per_frame_us(refuse, repeats),
        "refuse_over_rate_us": _per_frame_us(over_rate, repeats - 1),
        "frame_bytes": len(frames[0]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2000)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    results: dict[str, dict[str, dict[str, float]]] = {}
    for label, size in SIZES.items():
        results[label] = {s: measure(s, size, args.repeats) for s in SCHEMES}
    cols = ("seal_us", "accept_us", "refuse_forged_us", "refuse_over_rate_us")
    print(f"{'message':>18} {'scheme':>12} {'bytes':>7} {'seal µs':>8} {'accept µs':>9} "
          f"{'forged µs':>9} {'over rate µs':>12}")  # fmt: skip
    for label, by_scheme in results.items():
        for s, r in by_scheme.items():
            print(f"{label:>18} {s:>12} {r['frame_bytes']:7.0f} {r['seal_us']:8.1f} "
                  f"{r['accept_us']:9.1f} {r['refuse_forged_us']:9.1f} "
                  f"{r['refuse_over_rate_us']:12.1f}")  # fmt: skip
        h, e = by_scheme["hmac-sha256"], by_scheme["ed25519"]
        ratios = [e[c] / h[c] for c in cols]
        print(f"{label:>18} {'ratio':>12} {'':>7} {ratios[0]:7.1f}x {ratios[1]:8.1f}x "
              f"{ratios[2]:8.1f}x {ratios[3]:11.1f}x")  # fmt: skip
    write_figures(args.json, {"results": results})


if __name__ == "__main__":
    main()
