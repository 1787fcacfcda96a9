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
    if v.dtype == np.uint64 and int(v.max()) >= 2**63:
        raise ValueError("varints: values must be below 2**63")
    v = v.astype(np.int64, copy=False)
    top = int(v.max())
    if top < 0x80:
        return v.astype(np.uint8).tobytes()  # the common case: every value one byte
    width = (top.bit_length() + 6) // 7
    if top < 2**31:
        v = v.astype(np.int32)  # half the memory traffic for the common sizes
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


def zigzag(values: np.ndarray) -> np.ndarray:
    """sint32/sint64 mapping of signed integers to unsigned ones (0, -1, 1, -2, ...)."""
    v = np.asarray(values, dtype=np.int64)
    return (v << 1) ^ (v >> 63)  # as int64: exact for |v| < 2**62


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
        if np.any(np.asarray(values) < 0):
            raise ValueError("negative value in an unsigned packed column")
        payload = varints(values)
    elif kind == "sint":
        payload = varints(zigzag(values))
    else:
        raise ValueError(f"unknown packed kind {kind!r}")
    return length_delimited(number, payload)
