"""The uplink message codec: sparse fp16 features where the smoothed PSM is confident.

``encode(features, psm)`` takes a contributor's channel-compressed feature map
(c, H, W) and its PSM probabilities (A, H, W). Cells are sent where the PSM's max
over anchors, smoothed by a fixed 5×5 Gaussian (σ = 1, as Where2comm), exceeds a
threshold — at most ``max_cells`` of them, most confident first. The bytes are::

    header  (struct, little endian): magic b"CNDR", version, c, A, H, W, n_cells,
                                     CRC-32 of the compressed body
    body    (zlib): cell indices (uint16 or uint32), features fp16 (n_cells × c),
                    PSM quantized to uint8 (A × H × W)

``decode(message, limits)`` checks before it allocates: the message size against
the grid's own bound, the header against the configured grid (c, A, H, W exactly,
n_cells ≤ max_cells), the CRC before inflating, then inflates into at most the
expected number of bytes, rejects trailing data and checks the decoded values
(strictly increasing cell indices, finite features within ``max_abs_feature``).
Every failure is a :class:`CodecError`. The CRC catches corruption, not forgery:
authenticating senders is the service's job. :class:`Decoded` stays sparse (the
sent cells and the uint8 PSM), so a decode allocates about what the message holds;
the dense maps are built on demand, by fusion, one chunk at a time.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from conductor.core.errors import ConductorError

MAGIC = b"CNDR"
VERSION = 2
_HEADER = struct.Struct("<4sBBBHHII")
MAX_CHANNELS = 255
MAX_SIDE = 2048


class CodecError(ConductorError, ValueError):
    """A feature message could not be decoded (typed so the edge can count it)."""


@dataclass(frozen=True)
class CodecConfig:
    threshold: float = 0.05
    max_cells: int = 768
    smooth_sigma: float = 1.0


def _deflate_bound(n: int) -> int:
    """zlib's compressBound: the most bytes ``n`` input bytes can compress to."""
    return n + (n >> 12) + (n >> 14) + (n >> 25) + 13


@dataclass(frozen=True)
class CodecLimits:
    """What the edge accepts: exactly its grid, at most ``max_cells`` cells."""

    channels: int = 8
    anchors: int = 2
    side: int = 100
    max_cells: int = 768
    max_abs_feature: float = 1.0e4

    def __post_init__(self) -> None:
        if not (0 < self.channels <= MAX_CHANNELS and 0 < self.anchors <= 255):
            raise CodecError(f"invalid limits: c={self.channels} A={self.anchors}")
        if not (0 < self.side <= MAX_SIDE and 0 <= self.max_cells <= self.side**2):
            raise CodecError(f"invalid limits: side={self.side} max_cells={self.max_cells}")
        if not (0 < self.max_abs_feature <= 65504.0):
            raise CodecError(f"invalid limits: max_abs_feature={self.max_abs_feature}")

    @property
    def index_dtype(self) -> np.dtype:
        return np.dtype(np.uint16 if self.side**2 <= 65536 else np.uint32)

    def body_bytes(self, cells: int) -> int:
        return cells * (self.index_dtype.itemsize + 2 * self.channels) + self.psm_bytes

    @property
    def psm_bytes(self) -> int:
        return self.anchors * self.side**2

    @property
    def max_message_bytes(self) -> int:
        """The largest well-formed message of this grid (longer ones are rejected)."""
        return _HEADER.size + _deflate_bound(self.body_bytes(self.max_cells))


@dataclass(frozen=True)
class Decoded:
    """One decoded message, sparse: ``cells`` (n,) int64 flat indices (strictly
    increasing), ``values`` (n, c) float32 features of those cells, ``psm_q``
    (A, H, W) uint8 PSM (probability × 255). ``features``, ``mask`` and ``psm`` are
    the dense views fusion wants (built on each access)."""

    cells: np.ndarray
    values: np.ndarray
    psm_q: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.values.shape[1], *self.psm_q.shape[1:])

    @property
    def features(self) -> np.ndarray:
        """(c, H, W) float32, zeros where nothing was sent."""
        c, h, w = self.shape
        out = np.zeros((c, h * w), np.float32)
        out[:, self.cells] = self.values.T
        return out.reshape(c, h, w)

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool, the cells that were sent."""
        _, h, w = self.shape
        out = np.zeros(h * w, dtype=bool)
        out[self.cells] = True
        return out.reshape(h, w)

    @property
    def psm(self) -> np.ndarray:
        """(A, H, W) float32 probabilities, quantized to 1/255."""
        return self.psm_q.astype(np.float32) / 255.0

    @property
    def confidence(self) -> np.ndarray:
        """(H, W) float32: the PSM's max over anchors (what fusion and selection use)."""
        return self.psm_q.max(axis=0).astype(np.float32) / 255.0

    @classmethod
    def from_dense(cls, features: np.ndarray, mask: np.ndarray, psm: np.ndarray) -> Decoded:
        """A Decoded from dense maps (warm-up and tests); no quantization of features."""
        cells = np.flatnonzero(mask).astype(np.int64)
        values = features.reshape(features.shape[0], -1)[:, cells].T.astype(np.float32)
        quant = np.clip(np.round(psm * 255.0), 0, 255).astype(np.uint8)
        return cls(cells, np.ascontiguousarray(values), quant)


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
    body = zlib.compress(
        cells.astype(index_dtype).tobytes() + values.tobytes() + quant.tobytes(), 6
    )
    return _HEADER.pack(MAGIC, VERSION, c, a, h, w, len(cells), zlib.crc32(body)) + body


def psm_only(message: bytes, step: int = 8) -> bytes:
    """The same message without its feature cells: header and PSM only, the PSM rounded
    to multiples of ``step``/255 (1: exact; 8, the default, keeps every value within
    0.016, far finer than the selector's thresholds of 0.1 to 0.5, and shrinks the PSM
    from ~5.8 KB to ~0.7 KB on locale-a). What an unselected contributor sends under the
    selective uplink: the edge still selects on its PSM. ``message`` is one this
    contributor encoded (CodecError if it does not parse)."""
    if not (isinstance(step, int) and 1 <= step <= 64):
        raise CodecError(f"PSM step must be an integer in [1, 64], got {step}")
    if len(message) < _HEADER.size:
        raise CodecError("truncated message")
    magic, version, c, a, h, w, n, crc = _HEADER.unpack_from(message)
    if magic != MAGIC or version != VERSION:
        raise CodecError("not a Conductor feature message of this version")
    body_in = memoryview(message)[_HEADER.size :]
    if zlib.crc32(body_in) != crc:
        raise CodecError("message body fails its CRC-32")
    index_bytes = 2 if h * w <= 65536 else 4
    psm_bytes = a * h * w
    expected = n * (index_bytes + 2 * c) + psm_bytes
    body = zlib.decompressobj().decompress(body_in, expected + 1)
    if len(body) != expected:
        raise CodecError(f"message body inflates to {len(body)} bytes, expected {expected}")
    psm = np.frombuffer(body, np.uint8, offset=expected - psm_bytes)
    if step > 1:
        psm = np.minimum(np.rint(psm / step) * step, 255).astype(np.uint8)
    out = zlib.compress(psm.tobytes(), 6)
    return _HEADER.pack(MAGIC, VERSION, c, a, h, w, 0, zlib.crc32(out)) + out


def decode(message: bytes, limits: CodecLimits = CodecLimits()) -> Decoded:
    """Inverse of :func:`encode` for a message of ``limits``' grid; raises
    :class:`CodecError` on anything else, having allocated at most about the
    message's own decoded size."""
    if not isinstance(message, bytes | bytearray | memoryview):
        raise CodecError(f"message must be bytes, got {type(message).__name__}")
    size = len(message)
    if size > limits.max_message_bytes:
        raise CodecError(
            f"message of {size} bytes exceeds the {limits.max_message_bytes}-byte limit"
        )
    if size < _HEADER.size:
        raise CodecError(f"truncated message: {size} bytes, header needs {_HEADER.size}")
    magic, version, c, a, h, w, n, crc = _HEADER.unpack_from(message)
    if magic != MAGIC:
        raise CodecError("not a Conductor feature message (bad magic)")
    if version != VERSION:
        raise CodecError(f"unsupported message version {version}")
    grid = (limits.channels, limits.anchors, limits.side, limits.side)
    if (c, a, h, w) != grid:
        raise CodecError(f"message grid c={c} A={a} H={h} W={w}, the edge's is {grid}")
    if n > limits.max_cells:
        raise CodecError(f"message sends {n} cells, the limit is {limits.max_cells}")
    body_in = memoryview(message)[_HEADER.size :]
    if zlib.crc32(body_in) != crc:
        raise CodecError("message body fails its CRC-32 (corrupt or truncated)")
    expected = limits.body_bytes(n)
    try:
        inflater = zlib.decompressobj()
        body = inflater.decompress(body_in, expected + 1)
    except zlib.error as exc:
        raise CodecError(f"corrupt message body ({exc})") from None
    if len(body) != expected or not inflater.eof or inflater.unconsumed_tail:
        raise CodecError(f"message body inflates to {len(body)}+ bytes, expected {expected}")
    if inflater.unused_data:
        raise CodecError(f"{len(inflater.unused_data)} bytes of trailing data after the body")
    off = n * limits.index_dtype.itemsize
    cells = np.frombuffer(body, dtype=limits.index_dtype, count=n).astype(np.int64)
    half = np.frombuffer(body, dtype=np.float16, count=n * c, offset=off).reshape(n, c)
    if n and (cells[-1] >= h * w or np.any(np.diff(cells) <= 0)):
        raise CodecError("cell indices out of range or not strictly increasing")
    values = half.astype(np.float32)
    if not np.all(np.isfinite(values)):
        raise CodecError("message features contain NaN or infinite values")
    if n and float(np.abs(values).max()) > limits.max_abs_feature:
        raise CodecError(f"message features exceed ±{limits.max_abs_feature:g}")
    psm_q = np.frombuffer(body, dtype=np.uint8, offset=off + n * c * 2).reshape(a, h, w)
    return Decoded(cells, values, psm_q)
