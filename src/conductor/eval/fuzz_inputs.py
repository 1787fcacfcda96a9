"""Fuzz inputs for the two decoders (the tests and ``benchmarks/fuzz_decoders.py``):
valid seed messages, and structure-aware mutations that keep the outer checks (zstd
frame or zlib stream, CRC) valid so that the inner checks are reached. The raw mutations are
``conductor.core.mutate``'s."""

from __future__ import annotations

import zlib
from collections.abc import Iterator

import numpy as np

from conductor.core.contracts import Forecast, PredictionSource, Tracks, WorldModel
from conductor.core.mutate import STRATEGIES, mutate, mutations
from conductor.edge import wire
from conductor.perception import codec


def codec_seeds(limits: codec.CodecLimits, count: int = 6, seed: int = 0) -> list[bytes]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        c, side = limits.channels, limits.side
        feats = rng.normal(size=(c, side, side)).astype(np.float32)
        psm = np.zeros((limits.anchors, side, side), np.float32)
        hot = rng.integers(0, side, (20 * (k + 1), 2))
        psm[:, hot[:, 0], hot[:, 1]] = rng.uniform(0.3, 1.0, (limits.anchors, len(hot)))
        cfg = codec.CodecConfig(max_cells=limits.max_cells)
        boxes = np.zeros((3 * k, codec.BOX_FIELDS), np.float32)  # the first seed has none
        boxes[:, :2] = rng.uniform(-40, 40, (3 * k, 2))
        boxes[:, 3:6] = (4.5, 1.9, 1.6)
        boxes[:, 7] = rng.uniform(0.2, 1.0, 3 * k)
        out.append(codec.encode(feats, psm, cfg, boxes))
    return out


def codec_cases(seeds: list[bytes], rng: np.random.Generator, count: int) -> Iterator[bytes]:
    """Half raw mutations, half mutations of the header or the inflated body with a
    correct CRC over a recompressed body."""
    raw = mutations(seeds, rng, count - count // 2)
    for _, m in raw:
        yield m
    h = codec._HEADER.size
    for k in range(count // 2):
        msg = seeds[int(rng.integers(len(seeds)))]
        fields = list(codec._HEADER.unpack_from(msg))
        body = zlib.decompress(msg[h:])
        strategy = STRATEGIES[k % len(STRATEGIES)]
        if k % 3 == 0:  # a forged header field: c, A, H, W, cells or boxes
            i = int(rng.integers(2, 8))
            fields[i] = int(rng.choice([0, 1, 2, 255, 256, 2**16 - 1, fields[i] + 1]))
            fields[i] = min(fields[i], 255 if i < 4 else (2**32 - 1 if i == 6 else 2**16 - 1))
        else:
            body = mutate(body, body, strategy, rng)
        packed = zlib.compress(body)
        fields[-1] = zlib.crc32(packed)
        yield codec._HEADER.pack(*fields) + packed


def world(m: int, seed: int) -> WorldModel:
    rng = np.random.default_rng(seed)
    boxes = np.zeros((m, 7), np.float32)
    boxes[:, :2] = rng.uniform(-60, 60, (m, 2))
    boxes[:, 2:6] = (0.8, 4.5, 1.9, 1.6)
    speed = np.where(np.arange(m) % 2 == 0, rng.uniform(3, 14, m), 0.0)
    vel = np.zeros((m, 3), np.float32)
    vel[:, 0] = speed
    ids = np.arange(1, m + 1, dtype=np.int64)
    tracks = Tracks(
        ids, boxes, vel, np.full(m, 0.3, np.float32), np.full(m, 12, np.int32),
        np.full(m, 10, np.int32), np.full(m, 4.9), rng.integers(0, 5, m).astype(np.int8),
    )  # fmt: skip
    t = np.arange(1, 51) * 0.1
    along = np.broadcast_to(speed[:, None, None] * t[None, None, :], (m, 6, 50))
    traj = boxes[:, None, None, :2] + np.stack([along, rng.normal(0, 0.05, (m, 6, 50))], -1)
    source = np.where(speed > 0, PredictionSource.FRESH, PredictionSource.STATIONARY)
    probs = np.full((m, 6), 1 / 6, np.float32)
    forecast = Forecast(ids.copy(), traj.astype(np.float32), probs, source.astype(np.int8), 4.9)
    return WorldModel(4.9, 5.0, tracks, forecast, 2, np.array([0, 7, 9], np.int64))


def wire_seeds(count: int = 5) -> list[bytes]:
    """Seeds in both compressions (zstd, the default, first) and two resolutions."""
    formats = (wire.WireFormat(), wire.WireFormat("zlib", resolution_cm=3))
    sizes = (0, 1, 3, 12, 40)[:count]
    return [wire.serialize(world(m, m), m, fmt=fmt) for fmt in formats for m in sizes]


def wire_cases(seeds: list[bytes], rng: np.random.Generator, count: int) -> Iterator[bytes]:
    """Half raw mutations of the compressed bytes, half mutations of the inflated
    protobuf message, recompressed (so the parser and the validators see them)."""
    for _, m in mutations(seeds, rng, count - count // 2):
        yield m
    inner = [wire.inflate(s) for s in seeds]
    zlib_format = wire.WireFormat("zlib")
    for k, (_, m) in enumerate(mutations(inner, rng, count // 2)):
        yield wire.compress(m, zlib_format if k % 4 == 3 else wire.WireFormat())
