"""The uplink message codec: sparse fp16 features where the smoothed PSM is confident.

``encode(features, psm)`` takes a contributor's channel-compressed feature map
(c, H, W) and its PSM probabilities (A, H, W). Cells are sent where the PSM's max
over anchors, smoothed by a fixed 5×5 Gaussian (σ = 1, as Where2comm), exceeds a
threshold — at most ``max_cells`` of them, most confident first. The bytes are::

    header  (struct, little endian): magic b"CNDR", version, c, A, H, W, n_cells
    body    (zlib): cell indices (uint16 or uint32), features fp16 (n_cells × c),
                    PSM quantized to uint8 (A × H × W)

``decode`` validates everything and raises :class:`CodecError` on truncated,
oversized, malformed or non-finite input, so a bad message never reaches fusion.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from conductor.core.errors import ConductorError

MAGIC = b"CNDR"
VERSION = 1
_HEADER = struct.Struct("<4sBBBHHI")
MAX_MESSAGE_BYTES = 256 * 1024
MAX_CHANNELS = 256
MAX_SIDE = 2048


class CodecError(ConductorError, ValueError):
    """A feature message could not be decoded (typed so the edge can count it)."""


@dataclass(frozen=True)
class CodecConfig:
    threshold: float = 0.05
    max_cells: int = 768
    smooth_sigma: float = 1.0


@dataclass(frozen=True)
class Decoded:
    """features (c, H, W) float32 with zeros where nothing was sent; mask (H, W) bool;
    psm (A, H, W) float32 probabilities (quantized to 1/255)."""

    features: np.ndarray
    mask: np.ndarray
    psm: np.ndarray


def _gaussian_kernel(sigma: float, size: int = 5) -> np.ndarray:
    r = np.arange(size) - size // 2
    k = np.exp(-(r[:, None] ** 2 + r[None, :] ** 2) / (2 * sigma**2)) / (2 * np.pi * sigma)
    return k


def smoothed_confidence(psm: np.ndarray, sigma: float = 1.0) -> np.ndarray:
    """Max over anchors, then the fixed Gaussian filter (same size output)."""
    conf = psm.max(axis=0).astype(np.float64)
    k = _gaussian_kernel(sigma)
    pad = k.shape[0] // 2
    padded = np.pad(conf, pad)
    h, w = conf.shape
    out = np.zeros_like(conf)
    for dy in range(k.shape[0]):
        for dx in range(k.shape[1]):
            out += k[dy, dx] * padded[dy : dy + h, dx : dx + w]
    return out


def select_cells(psm: np.ndarray, cfg: CodecConfig) -> np.ndarray:
    """Sorted flat indices of the cells a contributor sends."""
    conf = smoothed_confidence(psm, cfg.smooth_sigma).reshape(-1)
    idx = np.nonzero(conf > cfg.threshold)[0]
    if idx.size > cfg.max_cells:
        idx = idx[np.argsort(-conf[idx], kind="stable")[: cfg.max_cells]]
    return np.sort(idx)


def encode(features: np.ndarray, psm: np.ndarray, cfg: CodecConfig = CodecConfig()) -> bytes:
    """Bytes of one message. features: (c, H, W) float; psm: (A, H, W) in [0, 1]."""
    if features.ndim != 3 or psm.ndim != 3 or features.shape[1:] != psm.shape[1:]:
        raise CodecError(f"shapes disagree: features {features.shape}, psm {psm.shape}")
    c, h, w = features.shape
    a = psm.shape[0]
    if not (0 < c <= MAX_CHANNELS and 0 < a <= 255 and 0 < h <= MAX_SIDE and 0 < w <= MAX_SIDE):
        raise CodecError(f"unsupported sizes c={c} A={a} H={h} W={w}")
    if not (np.all(np.isfinite(features)) and np.all(np.isfinite(psm))):
        raise CodecError("features or psm contain NaN or infinite values")
    cells = select_cells(psm, cfg)
    index_dtype = np.uint16 if h * w <= 65536 else np.uint32
    values = features.reshape(c, -1)[:, cells].T.astype(np.float16)
    if not np.all(np.isfinite(values)):
        raise CodecError("features overflow fp16")
    quant = np.clip(np.round(psm * 255.0), 0, 255).astype(np.uint8)
    body = cells.astype(index_dtype).tobytes() + values.tobytes() + quant.tobytes()
    header = _HEADER.pack(MAGIC, VERSION, c, a, h, w, len(cells))
    return header + zlib.compress(body, 6)


def decode(message: bytes, max_bytes: int = MAX_MESSAGE_BYTES) -> Decoded:
    """Inverse of :func:`encode`; raises :class:`CodecError` on any malformed input."""
    if not isinstance(message, bytes | bytearray | memoryview):
        raise CodecError(f"message must be bytes, got {type(message).__name__}")
    message = bytes(message)
    if len(message) > max_bytes:
        raise CodecError(f"message of {len(message)} bytes exceeds the {max_bytes}-byte limit")
    if len(message) < _HEADER.size:
        raise CodecError(f"truncated message: {len(message)} bytes, header needs {_HEADER.size}")
    magic, version, c, a, h, w, n = _HEADER.unpack_from(message)
    if magic != MAGIC:
        raise CodecError("not a Conductor feature message (bad magic)")
    if version != VERSION:
        raise CodecError(f"unsupported message version {version}")
    if not (0 < c and 0 < a and 0 < h <= MAX_SIDE and 0 < w <= MAX_SIDE) or n > h * w:
        raise CodecError(f"invalid header sizes c={c} A={a} H={h} W={w} cells={n}")
    index_dtype = np.dtype(np.uint16 if h * w <= 65536 else np.uint32)
    expected = n * index_dtype.itemsize + n * c * 2 + a * h * w
    try:
        inflater = zlib.decompressobj()
        body = inflater.decompress(message[_HEADER.size :], expected + 1)
    except zlib.error as exc:
        raise CodecError(f"corrupt message body ({exc})") from None
    if len(body) != expected or not inflater.eof:
        raise CodecError(f"message body has {len(body)} bytes, expected {expected} (truncated?)")
    off = n * index_dtype.itemsize
    cells = np.frombuffer(body[:off], dtype=index_dtype).astype(np.int64)
    values = np.frombuffer(body[off : off + n * c * 2], dtype=np.float16).reshape(n, c)
    quant = np.frombuffer(body[off + n * c * 2 :], dtype=np.uint8).reshape(a, h, w)
    if n and (cells.max() >= h * w or np.any(np.diff(cells) <= 0)):
        raise CodecError("cell indices out of range or not strictly increasing")
    if not np.all(np.isfinite(values)):
        raise CodecError("message features contain NaN or infinite values")
    features = np.zeros((c, h * w), np.float32)
    features[:, cells] = values.T.astype(np.float32)
    mask = np.zeros(h * w, dtype=bool)
    mask[cells] = True
    return Decoded(features.reshape(c, h, w), mask.reshape(h, w), quant.astype(np.float32) / 255.0)
