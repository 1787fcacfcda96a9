import tracemalloc
import zlib
from dataclasses import replace

import numpy as np
import pytest

from conductor.perception import codec
from conductor.perception.codec import CodecConfig, CodecError, CodecLimits, decode, encode

SIDE = 40
LIMITS = CodecLimits(channels=8, anchors=2, side=SIDE, max_cells=SIDE * SIDE)


def _maps(seed=0, c=8, a=2, h=SIDE, w=SIDE):
    rng = np.random.default_rng(seed)
    feats = rng.normal(size=(c, h, w)).astype(np.float32)
    psm = np.zeros((a, h, w), np.float32)
    psm[0, 10:14, 20:25] = 0.9
    psm[1, 30, 5] = 0.7
    return feats, psm


def _message(header_fields: tuple, body: bytes, boxes: int = 0) -> bytes:
    """A hand-built message (``header_fields``: c, A, H, W, cells) of ``boxes`` boxes
    with a correct CRC over ``body`` (already compressed)."""
    fields = (*header_fields, boxes, zlib.crc32(body))
    return codec._HEADER.pack(codec.MAGIC, codec.VERSION, *fields) + body


def _boxes(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.zeros((n, codec.BOX_FIELDS), np.float32)
    out[:, :2] = rng.uniform(-30, 30, (n, 2))
    out[:, 3:6] = (4.5, 1.9, 1.6)
    out[:, 6] = rng.uniform(-np.pi, np.pi, n)
    out[:, 7] = rng.uniform(0.2, 1.0, n)
    out[:, 8] = rng.integers(0, 5, n)
    return out


def test_round_trip_within_fp16():
    feats, psm = _maps()
    out = decode(encode(feats, psm, CodecConfig(threshold=0.05, max_cells=10_000)), LIMITS)
    assert out.mask.any() and out.mask[12, 22] and not out.mask[0, 0]
    np.testing.assert_allclose(out.features[:, out.mask], feats[:, out.mask], rtol=1e-3, atol=1e-3)
    assert np.all(out.features[:, ~out.mask] == 0)
    np.testing.assert_allclose(out.psm, psm, atol=0.5 / 255 + 1e-6)
    # The sparse form is what was sent: the dense views are built from it.
    assert out.values.shape == (int(out.mask.sum()), 8) and out.shape == (8, SIDE, SIDE)
    again = codec.Decoded.from_dense(out.features, out.mask, out.psm)
    np.testing.assert_array_equal(again.features, out.features)
    np.testing.assert_array_equal(again.psm_q, out.psm_q)


def test_cells_are_capped_most_confident_first():
    feats, psm = _maps()
    out = decode(encode(feats, psm, CodecConfig(threshold=0.0001, max_cells=5)), LIMITS)
    assert out.mask.sum() == 5
    assert out.mask[11:13, 21:24].sum() >= 3


def test_malformed_messages_raise_codec_errors():
    feats, psm = _maps()
    msg = encode(feats, psm)
    for bad, fragment in [
        (msg[:10], "truncated"),
        (msg[:-5], "CRC"),
        (b"XXXX" + msg[4:], "magic"),
        (msg + b"\0" * 300_000, "exceeds"),
        (msg[:-1] + bytes([msg[-1] ^ 1]), "CRC"),
    ]:
        with pytest.raises(CodecError, match=fragment):
            decode(bad, LIMITS)
    with pytest.raises(CodecError):
        encode(feats[:, :10], psm)
    feats[0, 0, 0] = np.nan
    with pytest.raises(CodecError, match="NaN"):
        encode(feats, psm)
    with pytest.raises(CodecError):
        decode("not bytes", LIMITS)  # type: ignore[arg-type]


def test_values_are_checked_after_decoding():
    cells = np.array([0], np.uint16).tobytes()
    psm = bytes(2 * SIDE * SIDE)
    for value, fragment in [(np.nan, "NaN"), (np.inf, "NaN"), (3.0e4, "exceed")]:
        body = zlib.compress(cells + np.full(8, value, np.float16).tobytes() + psm)
        with pytest.raises(CodecError, match=fragment):
            decode(_message((8, 2, SIDE, SIDE, 1), body), LIMITS)
    unordered = np.array([5, 3], np.uint16).tobytes() + bytes(2 * 8 * 2) + psm
    with pytest.raises(CodecError, match="increasing"):
        decode(_message((8, 2, SIDE, SIDE, 2), zlib.compress(unordered)), LIMITS)


def test_the_header_must_match_the_configured_grid():
    feats, psm = _maps()
    good = encode(feats, psm)
    decode(good, LIMITS)
    for limits in (
        CodecLimits(channels=4, anchors=2, side=SIDE),
        CodecLimits(channels=8, anchors=1, side=SIDE),
        CodecLimits(channels=8, anchors=2, side=64),
    ):
        with pytest.raises(CodecError, match="grid|exceeds"):
            decode(good, limits)
    n_sent = int(decode(good, LIMITS).mask.sum())
    with pytest.raises(CodecError, match="cells"):
        decode(good, CodecLimits(channels=8, anchors=2, side=SIDE, max_cells=n_sent - 1))


def test_a_decompression_bomb_is_rejected_before_it_inflates():
    # A tiny message whose header claims the grid's full psm but whose body inflates
    # to far more than that: the decoder stops at the expected size.
    psm_bytes = 2 * SIDE * SIDE
    body = zlib.compress(bytes(psm_bytes + 20_000_000), 9)
    msg = _message((8, 2, SIDE, SIDE, 0), body)
    assert len(msg) < LIMITS.max_message_bytes
    tracemalloc.start()
    with pytest.raises(CodecError, match="inflates"):
        decode(msg, LIMITS)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 4 * LIMITS.max_message_bytes
    # A header claiming a huge grid is rejected by its sizes alone.
    huge = codec._HEADER.pack(codec.MAGIC, codec.VERSION, 255, 255, 2048, 2048, 0, 0, 0)
    with pytest.raises(CodecError, match="grid"):
        decode(huge + zlib.compress(b""), LIMITS)


def test_trailing_data_after_the_stream_is_rejected():
    feats, psm = _maps()
    msg = encode(feats, psm)
    body = msg[codec._HEADER.size :] + b"extra"
    fields = codec._HEADER.unpack_from(msg)[2:7]
    with pytest.raises(CodecError, match="trailing"):
        decode(_message(fields, body), LIMITS)


def test_boxes_travel_with_the_features_and_are_checked():
    feats, psm = _maps()
    sent = _boxes(5)
    out = decode(encode(feats, psm, boxes=sent), LIMITS)
    # centimetres, 1e-4 rad and 1/255 of score on the wire: 16 bytes a box
    np.testing.assert_allclose(out.boxes[:, :6], sent[:, :6], atol=0.005 + 1e-6)
    np.testing.assert_allclose(out.boxes[:, 6], sent[:, 6], atol=5e-5 + 1e-7)
    np.testing.assert_allclose(out.boxes[:, 7], sent[:, 7], atol=0.5 / 255 + 1e-6)
    np.testing.assert_array_equal(out.boxes[:, 8], sent[:, 8])
    assert decode(encode(feats, psm), LIMITS).boxes.shape == (0, codec.BOX_FIELDS)
    grown = len(encode(feats, psm, boxes=_boxes(100))) - len(encode(feats, psm))
    assert 0 < grown <= 100 * codec.BOX_BYTES + 64
    # a heading past π is sent as its equal within (-π, π]
    turned = sent.copy()
    turned[:, 6] += 2 * np.pi
    again = decode(encode(feats, psm, boxes=turned), LIMITS).boxes[:, 6]
    np.testing.assert_allclose(again, sent[:, 6], atol=1e-4)
    # each field is checked after decoding, whatever the sender's encoder allowed
    wire = np.frombuffer(_wire(sent), codec._BOX_WIRE).copy()
    cases = [
        ("xyz", (1, 0), 31_000, "beyond"),
        ("lwh", (2, 1), 0, "size"),
        ("lwh", (3, 2), 7_500, "size"),
        ("yaw", (4,), 32_000, "heading"),
        ("kind", (0,), 5, "class"),
    ]
    plain = zlib.decompress(encode(feats, psm)[codec._HEADER.size :])
    n_cells = codec._HEADER.unpack_from(encode(feats, psm))[6]
    for name, where, value, fragment in cases:
        bad = wire.copy()
        bad[name][where] = value
        body = zlib.compress(plain + bad.tobytes())
        with pytest.raises(CodecError, match=fragment):
            decode(_message((8, 2, SIDE, SIDE, n_cells), body, len(bad)), LIMITS)
    # more boxes than the edge accepts: rejected on the header, before inflating
    few = CodecLimits(channels=8, anchors=2, side=SIDE, max_cells=SIDE * SIDE, max_boxes=4)
    with pytest.raises(CodecError, match="boxes"):
        decode(encode(feats, psm, boxes=sent), few)
    # the encoder refuses what the wire form cannot carry
    for col, value in ((7, 1.5), (8, 2.5), (3, 0.0), (0, 400.0), (0, np.nan)):
        bad = sent.copy()
        bad[0, col] = value
        with pytest.raises(CodecError):
            encode(feats, psm, boxes=bad)
    with pytest.raises(CodecError, match="boxes"):
        encode(feats, psm, boxes=sent[:, :7])


def test_a_box_its_own_psm_does_not_support_is_left_out_and_counted():
    # cells of 1 m on the 40-cell grid (±20 m): the PSM is 0.9 on rows 10-13 × cols
    # 20-24 (y -9.5..-6.5, x 0.5..4.5) and 0.7 at row 30, col 5 (x -14.5, y 10.5)
    feats, psm = _maps()
    checked = CodecLimits(
        channels=8, anchors=2, side=SIDE, max_cells=SIDE * SIDE, cell_m=1.0, box_support_m=3.0
    )
    boxes = np.zeros((9, codec.BOX_FIELDS), np.float32)
    boxes[:, 3:6] = (4.5, 1.9, 1.6)
    boxes[:, [0, 1, 7]] = [
        (2.5, -8.0, 0.9),  # on the blob, as confident as it: kept
        (2.5, -8.0, 0.95),  # on the blob, more confident than any of its cells
        (7.0, -8.0, 0.5),  # 2.5 m from the blob's edge cell: kept
        (9.0, -8.0, 0.5),  # 4.5 m from it
        (-14.5, 10.5, 0.7),  # on the single cell: kept
        (-14.5, 10.5, 0.8),  # more confident than it
        (-14.5, -10.0, 0.3),  # where the PSM is empty
        (100.0, 0.0, 0.3),  # beyond the grid
        (-30.0, -8.0, 0.01),  # 10 m beyond its edge, the blob's row (nothing wraps round)
    ]
    message = encode(feats, psm, CodecConfig(max_cells=SIDE * SIDE), boxes=boxes)
    plain, out = decode(message, LIMITS), decode(message, checked)
    assert len(plain.boxes) == 9 and plain.unsupported_boxes == 0  # unchecked limits
    assert out.unsupported_boxes == 6
    np.testing.assert_allclose(out.boxes, plain.boxes[[0, 2, 4]])
    # the rest of the message decodes as sent
    np.testing.assert_array_equal(out.psm_q, plain.psm_q)
    np.testing.assert_array_equal(out.values, plain.values)
    with pytest.raises(CodecError, match="box_support_m"):
        CodecLimits(cell_m=1.0, box_support_m=float("nan"))


def _wire(boxes: np.ndarray) -> bytes:
    """The wire rows of ``boxes``, cut from a real message."""
    feats, psm = _maps()
    plain = zlib.decompress(encode(feats, psm, boxes=boxes)[codec._HEADER.size :])
    return plain[len(plain) - len(boxes) * codec.BOX_BYTES :]


def test_a_version_2_message_still_decodes_without_boxes():
    feats, psm = _maps()
    now = encode(feats, psm, boxes=_boxes(3))
    fields = codec._HEADER.unpack_from(now)
    plain = zlib.decompress(now[codec._HEADER.size :])
    body = zlib.compress(plain[: len(plain) - 3 * codec.BOX_BYTES])
    old = codec._HEADER_V2.pack(codec.MAGIC, 2, *fields[2:7], zlib.crc32(body)) + body
    out = decode(old, LIMITS)
    ref = decode(now, LIMITS)
    np.testing.assert_array_equal(out.values, ref.values)
    np.testing.assert_array_equal(out.psm_q, ref.psm_q)
    assert out.boxes.shape == (0, codec.BOX_FIELDS)
    with pytest.raises(CodecError, match="version"):
        decode(old[:4] + bytes([1]) + old[5:], LIMITS)


def test_the_default_limits_are_the_shipped_models_grid():
    from conductor.perception.model import BOX_SUPPORT_M, PerceptionConfig

    cfg = PerceptionConfig()
    # the same grid; the model's edge also checks each box against the sender's PSM
    assert cfg.codec_limits == replace(
        CodecLimits(), cell_m=cfg.grid.out_cell, box_support_m=BOX_SUPPORT_M
    )
    # The largest message the encoder can make for that grid passes the size check.
    rng = np.random.default_rng(1)
    side, c = cfg.grid.out_size, cfg.net.compressed_channels
    feats = rng.normal(size=(c, side, side)).astype(np.float32)
    psm = rng.uniform(size=(2, side, side)).astype(np.float32)
    msg = encode(feats, psm, cfg.codec)
    assert len(msg) <= cfg.codec_limits.max_message_bytes
    assert int(decode(msg, cfg.codec_limits).mask.sum()) == cfg.codec.max_cells


def test_smoothing_spreads_confidence():
    psm = np.zeros((1, 9, 9))
    psm[0, 4, 4] = 1.0
    conf = codec.smoothed_confidence(psm)
    assert conf[4, 4] > conf[4, 5] > conf[4, 6] > 0
    assert conf[0, 0] == 0


def test_a_psm_only_message_keeps_the_psm_within_half_a_step_and_no_features():
    feats, psm = _maps()
    psm[0, 0, :] = np.linspace(0, 1, SIDE)
    psm += np.random.default_rng(3).uniform(0, 0.05, psm.shape).astype(np.float32)  # sensor noise
    full = encode(feats, psm, CodecConfig(threshold=0.05, max_cells=10_000), _boxes(4))
    for step in (1, 8):
        lean = codec.psm_only(full, step)
        out = decode(lean, LIMITS)
        assert out.cells.size == 0 and not out.mask.any() and out.boxes.size == 0
        ref = decode(full, LIMITS).psm_q.astype(int)
        assert np.abs(out.psm_q.astype(int) - ref).max() <= step // 2
    assert len(codec.psm_only(full, 8)) < len(codec.psm_only(full, 1)) < len(full)
    with pytest.raises(CodecError):
        codec.psm_only(full[:-3])
    with pytest.raises(CodecError, match="step"):
        codec.psm_only(full, 0)
