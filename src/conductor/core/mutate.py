"""Seeded byte mutations for fuzzing decoders (tests and ``benchmarks/fuzz_decoders.py``).

``mutations(seed_messages, rng)`` yields endless variants of valid messages, each made
by one strategy, in the spirit of AFL's deterministic and havoc stages:

* ``truncate``: a prefix (every length is as likely);
* ``extend``: random or zero bytes appended;
* ``bitflip``: 1–8 single-bit flips;
* ``byte``: 1–8 bytes set to a boundary value (0, 1, 0x7F, 0x80, 0xFF);
* ``havoc``: 2–16 stacked random edits (flip, set, insert, delete, duplicate a span);
* ``splice``: the head of one message joined to the tail of another;
* ``header``: a little-endian 8/16/32-bit field at a random early offset set to a
  boundary value (0, 1, 2^k − 1, 2^k), the classic way to forge sizes;
* ``random``: random bytes of a random length.

Callers add their own structure-aware cases (forged headers, bombs) beside these.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

STRATEGIES = ("truncate", "extend", "bitflip", "byte", "havoc", "splice", "header", "random")
_BOUNDARY_BYTES = (0x00, 0x01, 0x7F, 0x80, 0xFF)


def _boundary_int(rng: np.random.Generator, bits: int) -> int:
    k = int(rng.integers(1, bits + 1))
    return int(rng.choice([0, 1, (1 << k) - 1, (1 << k) % (1 << bits), (1 << bits) - 1]))


def mutate(data: bytes, other: bytes, strategy: str, rng: np.random.Generator) -> bytes:
    """One mutation of ``data`` by ``strategy`` (``other`` feeds ``splice``)."""
    buf = bytearray(data)
    n = len(buf)
    if strategy == "truncate":
        return bytes(buf[: int(rng.integers(0, max(n, 1)))])
    if strategy == "extend":
        extra = int(rng.integers(1, 64))
        tail = bytes(extra) if rng.random() < 0.5 else rng.bytes(extra)
        return bytes(buf) + tail
    if strategy == "bitflip" and n:
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(n))
            buf[i] ^= 1 << int(rng.integers(8))
        return bytes(buf)
    if strategy == "byte" and n:
        for _ in range(int(rng.integers(1, 9))):
            buf[int(rng.integers(n))] = int(rng.choice(_BOUNDARY_BYTES))
        return bytes(buf)
    if strategy == "havoc":
        for _ in range(int(rng.integers(2, 17))):
            n = len(buf)
            op = int(rng.integers(5))
            if op == 0 and n:
                buf[int(rng.integers(n))] ^= 1 << int(rng.integers(8))
            elif op == 1 and n:
                buf[int(rng.integers(n))] = int(rng.integers(256))
            elif op == 2:
                at = int(rng.integers(n + 1))
                buf[at:at] = rng.bytes(int(rng.integers(1, 16)))
            elif op == 3 and n > 1:
                at = int(rng.integers(n))
                del buf[at : at + int(rng.integers(1, 16))]
            elif op == 4 and n > 1:
                a = int(rng.integers(n))
                span = bytes(buf[a : a + int(rng.integers(1, 32))])
                at = int(rng.integers(len(buf) + 1))
                buf[at:at] = span
        return bytes(buf)
    if strategy == "splice":
        cut_a = int(rng.integers(n + 1))
        cut_b = int(rng.integers(len(other) + 1))
        return bytes(buf[:cut_a]) + other[cut_b:]
    if strategy == "header" and n >= 4:
        width = int(rng.choice([1, 2, 4]))
        at = int(rng.integers(0, max(1, min(n - width, 32))))
        value = _boundary_int(rng, 8 * width)
        buf[at : at + width] = value.to_bytes(width, "little")
        return bytes(buf)
    return rng.bytes(int(rng.integers(0, 2 * n + 2)))  # "random", or a strategy with no room


def mutations(
    seeds: Sequence[bytes], rng: np.random.Generator, count: int
) -> Iterator[tuple[str, bytes]]:
    """``count`` (strategy, mutated message) pairs from ``seeds``, round-robin."""
    for k in range(count):
        strategy = STRATEGIES[k % len(STRATEGIES)]
        a = seeds[int(rng.integers(len(seeds)))]
        b = seeds[int(rng.integers(len(seeds)))]
        yield strategy, mutate(a, b, strategy, rng)
