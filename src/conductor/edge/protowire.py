"""Protocol-buffer wire primitives for packed columns, vectorized with numpy.

Filling a repeated protobuf field from Python costs about 0.2 µs per element, so the
world model's ~20,000 path integers would take milliseconds. The protobuf encoding
of a packed repeated field is simple and fixed (tag, byte length, the values as
varints or little-endian fixed-width numbers), and a message may be sent as the
concatenation of its fields in any order, so the big columns are encoded here in
bulk and appended to what the generated class serializes. Any protobuf parser reads
the result as the ``.proto`` declares it (a test parses it with protoc's classes).
"""

from __future__ import annotations

import numpy as np

_LEN = 2  # wire type of length-delimited fields
_MAX_VARINT = 10


def varint(value: int) -> bytes:
    """One unsigned varint."""
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def varints(values: np.ndarray) -> bytes:
    """Unsigned varints of a (N,) array of integers in [0, 2**63), concatenated."""
    v = np.ascontiguousarray(values).ravel()
    if v.size == 0:
        return b""
    top = int(v.max())
    if top >= 2**63:
        raise ValueError("varints: values must be below 2**63")
    if top < 0x80:
        return v.astype(np.uint8).tobytes()  # every value one byte
    if top < 0x4000:
        return _two_byte_varints(v.astype(np.uint16))
    width = (top.bit_length() + 6) // 7
    v = v.astype(np.int32 if top < 2**31 else np.int64)  # less memory traffic when it fits
    nbytes = np.ones(v.size, np.int8)
    for k in range(1, width):
        nbytes += (v >> (7 * k)) > 0
    cols = np.empty((v.size, width), np.uint8)
    used = np.empty((v.size, width), bool)
    for k in range(width):
        more = nbytes > k + 1
        used[:, k] = nbytes > k
        cols[:, k] = (v >> (7 * k)) & 0x7F
        cols[:, k] |= more.view(np.uint8) << 7
    # take() of the used positions: several times faster than a boolean mask here
    return cols.ravel().take(np.flatnonzero(used.ravel())).tobytes()


def _two_byte_varints(u: np.ndarray) -> bytes:
    """Varints of uint16 values below 2**14: each as a little-endian 16-bit word
    (low 7 bits | continuation << 7, then the high 7 bits), the high byte dropped
    where the value fits one byte."""
    more = u >= 0x80
    word = u & 0x7F
    word |= more.view(np.uint8).astype(np.uint16) << 7
    word |= (u >> 7) << 8
    used = np.empty((u.size, 2), bool)
    used[:, 0] = True
    used[:, 1] = more
    return word.view(np.uint8).take(np.flatnonzero(used.ravel())).tobytes()


def zigzag(values: np.ndarray) -> np.ndarray:
    """sint32/sint64 mapping of signed integers to unsigned ones (0, -1, 1, -2, ...).
    Exact for |v| < 2**62; int32 arithmetic where the values fit (sint32 always)."""
    v = np.asarray(values)
    if v.dtype.kind != "i":
        v = v.astype(np.int64)
    if v.dtype.itemsize < 4 or (v.dtype.itemsize > 4 and v.size and _fits_int32(v)):
        v = v.astype(np.int32)
    out = v << 1
    out ^= v >> (8 * v.dtype.itemsize - 1)  # in place: numpy's a ^ b is slow here
    return out.view(np.uint32 if v.dtype.itemsize == 4 else np.uint64)


def _fits_int32(v: np.ndarray) -> bool:
    return bool(v.min() >= -(2**30) and v.max() < 2**30)  # room for the shift


def length_delimited(number: int, payload: bytes) -> bytes:
    """A length-delimited field (packed column or sub-message) with field ``number``."""
    return varint(number << 3 | _LEN) + varint(len(payload)) + payload


def packed(number: int, values: np.ndarray, kind: str) -> bytes:
    """A packed repeated field. kind: "float", "double", "uint" (uint32/uint64 and
    non-negative int32/int64), "sint" (sint32/sint64). Empty columns are omitted,
    as protobuf does."""
    if len(values) == 0:
        return b""
    if kind == "float":
        payload = np.ascontiguousarray(values, dtype="<f4").tobytes()
    elif kind == "double":
        payload = np.ascontiguousarray(values, dtype="<f8").tobytes()
    elif kind == "uint":
        if np.asarray(values).min() < 0:
            raise ValueError("negative value in an unsigned packed column")
        payload = varints(values)
    elif kind == "sint":
        payload = varints(zigzag(values))
    else:
        raise ValueError(f"unknown packed kind {kind!r}")
    return length_delimited(number, payload)


def read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    """One varint of ``buf`` at ``pos``: (value, position after it)."""
    value = shift = 0
    for k in range(pos, min(pos + _MAX_VARINT, len(buf))):
        byte = buf[k]
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, k + 1
        shift += 7
    raise ValueError("truncated or overlong varint")


def field_spans(buf: bytes, max_fields: int) -> list[tuple[int, int, int]]:
    """(field number, start, end) of each top-level field of a serialized message,
    the span covering tag and value; at most ``max_fields`` of them. Raises
    ValueError on anything protobuf would not parse (groups included)."""
    out: list[tuple[int, int, int]] = []
    pos, end = 0, len(buf)
    while pos < end:
        if len(out) == max_fields:
            raise ValueError(f"more than {max_fields} top-level fields")
        start = pos
        key, pos = read_varint(buf, pos)
        number, kind = key >> 3, key & 7
        if number == 0:
            raise ValueError("field number 0")
        if kind == 0:
            _, pos = read_varint(buf, pos)
        elif kind == 1:
            pos += 8
        elif kind == 5:
            pos += 4
        elif kind == _LEN:
            length, pos = read_varint(buf, pos)
            pos += length
        else:
            raise ValueError(f"wire type {kind}")
        if pos > end:
            raise ValueError("truncated field")
        out.append((number, start, pos))
    return out
