"""Fuzz both decoders at scale and report what docs/reliability.md states: per decoder,
how many mutated messages were decoded, rejected with the typed error, or escaped as
anything else (must be 0); the slowest and 99th-percentile decode; and the peak Python
allocation of a decode (tracemalloc, every 20th message; numpy's arrays and zlib's
output are counted, protobuf's C arena is not, which the 1 MiB inflate bound caps).

Mutations: ``conductor.core.mutate`` (truncate, extend, bitflip, byte, havoc,
splice, header, random) on valid messages, half of them structure-aware (the
inflated body or a header field mutated, then a valid zstd frame, zlib stream or CRC
rebuilt) so the inner checks are reached; plus forged headers and decompression bombs.
Times are taken (after ``gc.freeze()``: see main) on the 19 of 20 messages decoded with
tracemalloc off, after the first
1,000 messages have been decoded once (their one-time costs are reported apart).

Usage: python benchmarks/fuzz_decoders.py [--count N] [--seed S] [--json FILE]
"""

from __future__ import annotations

import argparse
import gc
import time
import tracemalloc
import zlib
from collections.abc import Callable, Iterable

import numpy as np
import zstandard

from conductor.core.provenance import write_figures
from conductor.edge import wire
from conductor.eval import fuzz_inputs
from conductor.perception import codec
from conductor.perception.model import PerceptionConfig

FORMATS = (wire.WireFormat(), wire.WireFormat("zlib"))
WARMUP = 1000


def bombs_codec(limits: codec.CodecLimits) -> list[bytes]:
    out = []
    for extra in (10_000_000, 30_000_000):
        body = zlib.compress(bytes(limits.psm_bytes + extra), 9)
        out.append(
            codec._HEADER.pack(
                codec.MAGIC, codec.VERSION, limits.channels, limits.anchors, limits.side,
                limits.side, 0, zlib.crc32(body),
            ) + body
        )  # fmt: skip
    for c, a, side, n in ((255, 255, 2048, 2**32 - 1), (limits.channels, 255, 2048, 0)):
        body = zlib.compress(b"")
        out.append(codec._HEADER.pack(codec.MAGIC, codec.VERSION, c, a, side, side, n, 0) + body)
    return out


def bombs_wire() -> list[bytes]:
    from conductor.edge import world_model_pb2 as pb

    msg = pb.WorldModel(version=2, waypoints=2**32 - 1, time_step=0.1)
    msg.objects.path_count.extend([2**32 - 1] * 3)
    many = pb.WorldModel(version=2, waypoints=50, time_step=0.1)
    many.objects.id.extend(range(200_000))
    zeros = bytes(50_000_000)
    unsized = zstandard.ZstdCompressor(level=19, write_content_size=False)
    return [
        zlib.compress(zeros, 9),
        zstandard.ZstdCompressor(level=19).compress(zeros),
        unsized.compress(zeros),
        *(wire.compress(m.SerializeToString(), fmt) for m in (msg, many) for fmt in FORMATS),
        bytes(5 << 20),
    ]


def fuzz(
    name: str,
    decode: Callable[[bytes], object],
    error: type[Exception],
    cases: Iterable[bytes],
) -> dict[str, object]:
    cases = list(cases)
    first = []  # a fresh process's first decodes pay one-time costs (imports, caches)
    for msg in cases[:WARMUP]:
        t0 = time.perf_counter()
        try:
            decode(msg)
        except Exception:
            pass
        first.append(time.perf_counter() - t0)
    counts = {"decoded": 0, "rejected": 0, "escaped": 0}
    times, peaks, escaped = [], [], []
    total = 0
    for k, msg in enumerate(cases):
        traced = k % 20 == 0
        if traced:
            tracemalloc.start()
        t0 = time.perf_counter()
        try:
            decode(msg)
            counts["decoded"] += 1
        except error:
            counts["rejected"] += 1
        except Exception as exc:  # what must never happen
            counts["escaped"] += 1
            escaped.append(f"{type(exc).__name__}: {exc}"[:200])
        elapsed = time.perf_counter() - t0
        if traced:  # read before this loop's own lists grow (their reallocation is not
            peaks.append(tracemalloc.get_traced_memory()[1])  # the decoder's)
            tracemalloc.stop()
        else:  # times only where tracemalloc is off: tracing slows every allocation
            times.append(elapsed)
        total = k + 1
    t = np.array(times) * 1e3
    row = {
        "decoder": name,
        "messages": total,
        "timed": len(times),
        **counts,
        "max_ms": float(t.max()),
        "first_calls_max_ms": float(max(first)) * 1e3,
        "p99_ms": float(np.percentile(t, 99)),
        "median_ms": float(np.median(t)),
        "peak_alloc_bytes": int(max(peaks)),
        "escaped_examples": escaped[:5],
    }
    print(
        f"{name:>6}: {row['messages']} messages, {counts['decoded']} decoded, "
        f"{counts['rejected']} rejected, {counts['escaped']} escaped; decode max "
        f"{row['max_ms']:.2f} ms (first {WARMUP} calls of a fresh process: "
        f"{row['first_calls_max_ms']:.1f} ms), p99 {row['p99_ms']:.3f} ms; peak allocation "
        f"{row['peak_alloc_bytes'] / 1024:.0f} KiB"
    )
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100_000, help="mutations per decoder")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--json", type=str)
    args = parser.parse_args()
    limits = PerceptionConfig().codec_limits  # the shipped grid
    rng = np.random.default_rng(args.seed)
    codec_msgs = [
        *bombs_codec(limits),
        *fuzz_inputs.codec_cases(fuzz_inputs.codec_seeds(limits), rng, args.count),
    ]
    wire_msgs = [*bombs_wire(), *fuzz_inputs.wire_cases(fuzz_inputs.wire_seeds(), rng, args.count)]
    # A full collection walks every object torch and the rest allocated at import
    # (~170,000): ~65 ms landing on whichever decode runs then. A long-running process
    # freezes what start-up built; so does this harness, to time the decoders.
    gc.freeze()
    rows = [
        fuzz("codec", lambda m: codec.decode(m, limits), codec.CodecError, codec_msgs),
        fuzz("wire", wire.deserialize, wire.WireError, wire_msgs),
    ]
    limits_row = {
        "codec_max_message_bytes": limits.max_message_bytes,
        "wire_max_bytes": wire.WireLimits().max_bytes,
    }
    print(
        f"limits: codec message <= {limits.max_message_bytes} B (4x = "
        f"{4 * limits.max_message_bytes / 1024:.0f} KiB), wire <= "
        f"{wire.WireLimits().max_bytes} B"
    )
    write_figures(args.json, {"seed": args.seed, "rows": rows, **limits_row})


if __name__ == "__main__":
    main()
