import struct
import zlib

import numpy as np
import pytest

from conductor.perception import codec
from conductor.perception.codec import CodecConfig, CodecError, decode, encode


def _maps(seed=0, c=8, a=2, h=40, w=40):
    rng = np.random.default_rng(seed)
    feats = rng.normal(size=(c, h, w)).astype(np.float32)
    psm = np.zeros((a, h, w), np.float32)
    psm[0, 10:14, 20:25] = 0.9
    psm[1, 30, 5] = 0.7
    return feats, psm


def test_round_trip_within_fp16():
    feats, psm = _maps()
    msg = encode(feats, psm, CodecConfig(threshold=0.05, max_cells=10_000))
    out = decode(msg)
    assert out.mask.any() and out.mask[12, 22] and not out.mask[0, 0]
    np.testing.assert_allclose(out.features[:, out.mask], feats[:, out.mask], rtol=1e-3, atol=1e-3)
    assert np.all(out.features[:, ~out.mask] == 0)
    np.testing.assert_allclose(out.psm, psm, atol=0.5 / 255 + 1e-6)


def test_cells_are_capped_most_confident_first():
    feats, psm = _maps()
    out = decode(encode(feats, psm, CodecConfig(threshold=0.0001, max_cells=5)))
    assert out.mask.sum() == 5
    assert out.mask[11:13, 21:24].sum() >= 3


def test_malformed_messages_raise_codec_errors():
    feats, psm = _maps()
    msg = encode(feats, psm)
    for bad, fragment in [
        (msg[:10], "truncated"),
        (msg[:-5], "truncated|corrupt"),
        (b"XXXX" + msg[4:], "magic"),
        (msg + b"\0" * 300_000, "exceeds"),
    ]:
        with pytest.raises(CodecError, match=fragment):
            decode(bad)
    # A well-formed message whose features are NaN.
    header = codec._HEADER.pack(codec.MAGIC, codec.VERSION, 1, 1, 2, 2, 1)
    body = np.array([0], np.uint16).tobytes() + np.array([np.nan], np.float16).tobytes()
    body += bytes(4)
    with pytest.raises(CodecError, match="NaN"):
        decode(header + zlib.compress(body))
    # Wrong shapes or NaN on the way in.
    with pytest.raises(CodecError):
        encode(feats[:, :10], psm)
    feats[0, 0, 0] = np.nan
    with pytest.raises(CodecError, match="NaN"):
        encode(feats, psm)
    with pytest.raises(CodecError):
        decode("not bytes")  # type: ignore[arg-type]
    assert struct.calcsize("<4sBBBHHI") == codec._HEADER.size


def test_smoothing_spreads_confidence():
    psm = np.zeros((1, 9, 9))
    psm[0, 4, 4] = 1.0
    conf = codec.smoothed_confidence(psm)
    assert conf[4, 4] > conf[4, 5] > conf[4, 6] > 0
    assert conf[0, 0] == 0
