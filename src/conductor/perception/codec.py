"""The uplink message codec: sparse fp16 features where the smoothed PSM is confident.

``encode(features, psm)`` takes a contributor's channel-compressed feature map
(c, H, W) and its PSM probabilities (A, H, W). Cells are sent where the PSM's max
over anchors, smoothed by a fixed 5×5 Gaussian (σ = 1, as Where2comm), exceeds a
threshold — at most ``max_cells`` of them, most confident first. The bytes are::

    header  (struct, little endian): magic b"CNDR", version, c, A, H, W, n_cells,
                                     n_boxes, CRC-32 of the compressed body
    body    (zlib): cell indices (uint16 or uint32), features fp16 (n_cells × c),
                    PSM quantized to uint8 (A × H × W),
                    boxes, 16 bytes each (x, y, z int16 cm; l, w, h uint16 cm;
                    yaw int16 in 1e-4 rad; score uint8 × 255; class uint8)

The boxes (version 3) are the contributor's own detections in its grid's
ground-aligned frame, at most ``CodecLimits.max_boxes`` of them: the edge refines the
fused map's boxes with them (``perception.box_refine``). Version 2 messages (no box
count, no boxes) still decode, with no boxes.

``decode(message, limits)`` checks before it allocates: the message size against
the grid's own bound, the header against the configured grid (c, A, H, W exactly,
n_cells ≤ max_cells), the CRC before inflating, then inflates into at most the
expected number of bytes, rejects trailing data and checks the decoded values
(strictly increasing cell indices, finite features within ``max_abs_feature``,
box centres inside ``max_box_range_m``, sizes in (0, ``max_box_size_m``], headings
within ±π, classes known; n_boxes ≤ ``max_boxes`` on the header).
Every failure is a :class:`CodecError`.

With ``CodecLimits.cell_m`` and ``box_support_m`` set (the edge's model sets both), a
box must also lie where the message's own PSM says something is: within
``box_support_m`` of a cell whose PSM (max over anchors) is at least the box's score,
less one quantum. An honest box passes by construction (its score is the PSM at its own
anchor cell; measured on 8,637 boxes of six dev locales, the farthest such cell was
2.3 m away; the default reach is 4 m). A box the PSM does not support is left out of
``Decoded.boxes`` and counted in ``Decoded.unsupported_boxes``; the features, PSM and
other boxes of the message still decode (``decisions/2026-12-25-box-support.md``).
The CRC catches corruption, not forgery:
authenticating senders is the service's job. :class:`Decoded` stays sparse (the
sent cells and the uint8 PSM), so a decode allocates about what the message holds;
the dense maps are built on demand, by fusion, one chunk at a time.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

from conductor.core.contracts import ObjectClass
from conductor.core.errors import ConductorError
from conductor.core.geometry import wrap_angle

MAGIC = b"CNDR"
VERSION = 3
_HEADER = struct.Struct("<4sBBBHHIHI")
_HEADER_V2 = struct.Struct("<4sBBBHHII")  # no box count (decoded, never written)
BOX_FIELDS = 9  # x, y, z, l, w, h, yaw, score, class (core.contracts.ObjectClass)
# a box on the wire: centimetres, 1e-4 rad, the score in 1/255
_BOX_WIRE = np.dtype(
    [("xyz", "<i2", (3,)), ("lwh", "<u2", (3,)), ("yaw", "<i2"), ("score", "u1"), ("kind", "u1")]
)
BOX_BYTES = _BOX_WIRE.itemsize  # 16
_BOX_REACH_M = 327.67  # the most an int16 of centimetres holds
_BOX_SIZE_REACH_M = 655.35  # the most a uint16 of centimetres holds
MAX_BOXES = 65535
N_CLASSES = len(ObjectClass)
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
    max_boxes: int = 200  # the detector's max_detections
    max_box_range_m: float = 300.0  # |x|, |y|, |z| of a box centre in the sender's frame
    max_box_size_m: float = 40.0  # a box's length, width and height
    # the sender grid's PSM cell (m) and how far from PSM evidence at least as
    # confident as a box its centre may lie; either None: boxes are not checked
    # against the PSM
    cell_m: float | None = None
    box_support_m: float | None = None

    def __post_init__(self) -> None:
        if not (0 < self.channels <= MAX_CHANNELS and 0 < self.anchors <= 255):
            raise CodecError(f"invalid limits: c={self.channels} A={self.anchors}")
        if not (0 < self.side <= MAX_SIDE and 0 <= self.max_cells <= self.side**2):
            raise CodecError(f"invalid limits: side={self.side} max_cells={self.max_cells}")
        if not (0 < self.max_abs_feature <= 65504.0):
            raise CodecError(f"invalid limits: max_abs_feature={self.max_abs_feature}")
        if not (0 <= self.max_boxes <= MAX_BOXES):
            raise CodecError(f"invalid limits: max_boxes={self.max_boxes}")
        if not (
            0 < self.max_box_range_m <= _BOX_REACH_M
            and 0 < self.max_box_size_m <= _BOX_SIZE_REACH_M
        ):
            raise CodecError(
                f"invalid limits: max_box_range_m={self.max_box_range_m} "
                f"max_box_size_m={self.max_box_size_m}"
            )

        for name in ("cell_m", "box_support_m"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise CodecError(f"invalid limits: {name}={value}")

    @property
    def index_dtype(self) -> np.dtype:
        return np.dtype(np.uint16 if self.side**2 <= 65536 else np.uint32)

    def body_bytes(self, cells: int, boxes: int = 0) -> int:
        return (
            cells * (self.index_dtype.itemsize + 2 * self.channels)
            + self.psm_bytes
            + boxes * BOX_BYTES
        )

    @property
    def psm_bytes(self) -> int:
        return self.anchors * self.side**2

    @property
    def max_message_bytes(self) -> int:
        """The largest well-formed message of this grid (longer ones are rejected)."""
        return _HEADER.size + _deflate_bound(self.body_bytes(self.max_cells, self.max_boxes))


@dataclass(frozen=True)
class Decoded:
    """One decoded message, sparse: ``cells`` (n,) int64 flat indices (strictly
    increasing), ``values`` (n, c) float32 features of those cells, ``psm_q``
    (A, H, W) uint8 PSM (probability × 255), ``boxes`` (m, 9) float32 the sender's own
    detections in its grid's ground-aligned frame (x, y, z, l, w, h, yaw, score, class; none
    from a version 2 message). ``features``, ``mask`` and ``psm`` are the dense views
    fusion wants (built on each access)."""

    cells: np.ndarray
    values: np.ndarray
    psm_q: np.ndarray
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, BOX_FIELDS), np.float32))
    # boxes the message sent that its own PSM does not support (left out of ``boxes``)
    unsupported_boxes: int = 0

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


def encode(
    features: np.ndarray,
    psm: np.ndarray,
    cfg: CodecConfig = CodecConfig(),
    boxes: np.ndarray | None = None,
) -> bytes:
    """Bytes of one message. features: (c, H, W) float; psm: (A, H, W) in [0, 1];
    boxes: (m, 9) the sender's own detections (x, y, z, l, w, h, yaw, score, class) in
    its grid's ground-aligned frame, or None for none."""
    if features.ndim != 3 or psm.ndim != 3 or features.shape[1:] != psm.shape[1:]:
        raise CodecError(f"shapes disagree: features {features.shape}, psm {psm.shape}")
    box_bytes = _box_bytes(boxes)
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
        cells.astype(index_dtype).tobytes() + values.tobytes() + quant.tobytes() + box_bytes, 6
    )
    n_boxes = len(box_bytes) // BOX_BYTES
    return _HEADER.pack(MAGIC, VERSION, c, a, h, w, len(cells), n_boxes, zlib.crc32(body)) + body


def _box_bytes(boxes: np.ndarray | None) -> bytes:
    """The wire form of (m, 9) float boxes (CodecError where a field does not fit it)."""
    if boxes is None:
        return b""
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != BOX_FIELDS or arr.shape[0] > MAX_BOXES:
        raise CodecError(f"boxes must be (m ≤ {MAX_BOXES}, {BOX_FIELDS}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CodecError("boxes contain NaN or infinite values")
    if np.any(np.abs(arr[:, :3]) > _BOX_REACH_M) or np.any(arr[:, 3:6] > _BOX_SIZE_REACH_M):
        raise CodecError("a box lies or reaches beyond what the wire form holds")
    if np.any(arr[:, 3:6] <= 0) or np.any((arr[:, 7] < 0) | (arr[:, 7] > 1)):
        raise CodecError("a box has a size ≤ 0 or a score outside [0, 1]")
    kind = arr[:, 8]
    if np.any(kind != np.round(kind)) or np.any((kind < 0) | (kind >= N_CLASSES)):
        raise CodecError(f"a box's class is not one of 0..{N_CLASSES - 1}")
    wire = np.zeros(len(arr), _BOX_WIRE)
    wire["xyz"] = np.round(arr[:, :3] * 100.0)
    wire["lwh"] = np.maximum(np.round(arr[:, 3:6] * 100.0), 1)
    wire["yaw"] = np.round(wrap_angle(arr[:, 6]) * 1e4)
    wire["score"] = np.round(arr[:, 7] * 255.0)
    wire["kind"] = kind
    return wire.tobytes()


def _read_header(message: bytes | bytearray | memoryview) -> tuple[int, ...]:
    """(version, c, A, H, W, n_cells, n_boxes, crc, header size) of a version 2 or 3
    message; CodecError if it is neither."""
    size = len(message)
    if size < _HEADER_V2.size:
        raise CodecError(f"truncated message: {size} bytes, header needs {_HEADER_V2.size}")
    if bytes(message[:4]) != MAGIC:
        raise CodecError("not a Conductor feature message (bad magic)")
    version = message[4]
    if version == 2:
        _, _, c, a, h, w, n, crc = _HEADER_V2.unpack_from(message)
        return version, c, a, h, w, n, 0, crc, _HEADER_V2.size
    if version != VERSION:
        raise CodecError(f"unsupported message version {version}")
    if size < _HEADER.size:
        raise CodecError(f"truncated message: {size} bytes, header needs {_HEADER.size}")
    _, _, c, a, h, w, n, m, crc = _HEADER.unpack_from(message)
    return version, c, a, h, w, n, m, crc, _HEADER.size


def psm_only(message: bytes, step: int = 8) -> bytes:
    """The same message without its feature cells: header and PSM only, the PSM rounded
    to multiples of ``step``/255 (1: exact; 8, the default, keeps every value within
    0.016, far finer than the selector's thresholds of 0.1 to 0.5, and shrinks the PSM
    from ~5.8 KB to ~0.7 KB on locale-a). What an unselected contributor sends under the
    selective uplink: the edge still selects on its PSM. ``message`` is one this
    contributor encoded (CodecError if it does not parse)."""
    if not (isinstance(step, int) and 1 <= step <= 64):
        raise CodecError(f"PSM step must be an integer in [1, 64], got {step}")
    _, c, a, h, w, n, m, crc, head = _read_header(message)
    body_in = memoryview(message)[head:]
    if zlib.crc32(body_in) != crc:
        raise CodecError("message body fails its CRC-32")
    index_bytes = 2 if h * w <= 65536 else 4
    psm_bytes = a * h * w
    features_end = n * (index_bytes + 2 * c)
    expected = features_end + psm_bytes + m * BOX_BYTES
    body = zlib.decompressobj().decompress(body_in, expected + 1)
    if len(body) != expected:
        raise CodecError(f"message body inflates to {len(body)} bytes, expected {expected}")
    psm = np.frombuffer(body, np.uint8, count=psm_bytes, offset=features_end)
    if step > 1:
        psm = np.minimum(np.rint(psm / step) * step, 255).astype(np.uint8)
    out = zlib.compress(psm.tobytes(), 6)
    return _HEADER.pack(MAGIC, VERSION, c, a, h, w, 0, 0, zlib.crc32(out)) + out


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
    _, c, a, h, w, n, m, crc, head = _read_header(message)
    grid = (limits.channels, limits.anchors, limits.side, limits.side)
    if (c, a, h, w) != grid:
        raise CodecError(f"message grid c={c} A={a} H={h} W={w}, the edge's is {grid}")
    if n > limits.max_cells:
        raise CodecError(f"message sends {n} cells, the limit is {limits.max_cells}")
    if m > limits.max_boxes:
        raise CodecError(f"message sends {m} boxes, the limit is {limits.max_boxes}")
    body_in = memoryview(message)[head:]
    if zlib.crc32(body_in) != crc:
        raise CodecError("message body fails its CRC-32 (corrupt or truncated)")
    expected = limits.body_bytes(n, m)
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
    psm_off = off + n * c * 2
    psm_q = np.frombuffer(body, dtype=np.uint8, count=a * h * w, offset=psm_off).reshape(a, h, w)
    wire = np.frombuffer(body, dtype=_BOX_WIRE, count=m, offset=psm_off + a * h * w)
    boxes = _checked_boxes(wire, limits)
    if len(boxes) and limits.cell_m is not None and limits.box_support_m is not None:
        keep = supported_boxes(boxes, psm_q, limits.cell_m, limits.box_support_m)
        if not keep.all():
            return Decoded(cells, values, psm_q, boxes[keep], int((~keep).sum()))
    return Decoded(cells, values, psm_q, boxes)


def supported_boxes(
    boxes: np.ndarray, psm_q: np.ndarray, cell_m: float, reach_m: float
) -> np.ndarray:
    """(m,) bool: each (m, 9) box has, within ``reach_m`` of its centre, a cell of the
    (A, S, S) uint8 PSM (a grid of ``cell_m`` cells centred on the sender) whose max over
    anchors is at least the box's quantized score less one quantum."""
    best = psm_q.max(axis=0)
    side = best.shape[0]
    half = side * cell_m / 2.0
    k = int(np.ceil(reach_m / cell_m))
    centre = -half + (np.arange(side) + 0.5) * cell_m
    need = np.round(boxes[:, 7].astype(np.float64) * 255.0) - 1
    out = np.zeros(len(boxes), bool)
    for i, (x, y) in enumerate(boxes[:, :2].astype(np.float64)):
        r0, c0 = int(np.floor((y + half) / cell_m)), int(np.floor((x + half) / cell_m))
        rows = slice(min(max(r0 - k, 0), side), min(max(r0 + k + 1, 0), side))
        cols = slice(min(max(c0 - k, 0), side), min(max(c0 + k + 1, 0), side))
        window = best[rows, cols]
        if not window.size:
            continue
        near = np.hypot(centre[cols][None, :] - x, centre[rows][:, None] - y) <= reach_m
        out[i] = bool(np.any(window[near] >= need[i]))
    return out


def _checked_boxes(wire: np.ndarray, limits: CodecLimits) -> np.ndarray:
    """(m, 9) float32 boxes from their wire form, each field checked."""
    out = np.zeros((len(wire), BOX_FIELDS), np.float32)
    if not len(wire):
        return out
    out[:, :3] = wire["xyz"] / 100.0
    out[:, 3:6] = wire["lwh"] / 100.0
    out[:, 6] = wire["yaw"] / 1e4
    out[:, 7] = wire["score"] / 255.0
    out[:, 8] = wire["kind"]
    if float(np.abs(out[:, :3]).max()) > limits.max_box_range_m:
        raise CodecError(f"a message box lies beyond ±{limits.max_box_range_m:g} m")
    sizes = out[:, 3:6]
    if float(sizes.min()) <= 0 or float(sizes.max()) > limits.max_box_size_m:
        raise CodecError(f"a message box's size is outside (0, {limits.max_box_size_m:g}] m")
    if float(np.abs(out[:, 6]).max()) > np.pi + 1e-3:
        raise CodecError("a message box's heading is outside ±π")
    if float(out[:, 8].max()) >= N_CLASSES:
        raise CodecError(f"a message box's class is not one of 0..{N_CLASSES - 1}")
    return out
