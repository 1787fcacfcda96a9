"""The bulk column encoder writes exactly what protobuf's own encoder writes."""

import numpy as np
import pytest

from conductor.edge import world_model_pb2 as pb
from conductor.edge.protowire import packed, varints, zigzag


@pytest.mark.parametrize("scale", [10, 100, 10_000, 2**31])
def test_packed_sint32_is_byte_identical_to_protobuf(scale):
    rng = np.random.default_rng(scale % 97)
    values = np.clip(rng.normal(0, scale, 3000), -(2**31), 2**31 - 1).astype(np.int64)
    values[:5] = (0, -1, 1, 2**31 - 1, -(2**31))
    ref = pb.Paths()
    ref.xy_cm.extend(values.tolist())
    assert packed(2, values, "sint") == ref.SerializeToString()


def test_packed_unsigned_float_and_double_columns_match_protobuf():
    rng = np.random.default_rng(1)
    ids = np.concatenate([[0, 1, 127, 128, 16383, 16384], rng.integers(0, 2**63 - 1, 200)])
    floats = rng.normal(0, 50, 210).astype(np.float32)
    doubles = rng.normal(0, 1e6, 210)
    ref = pb.Objects()
    ref.id.extend(ids.tolist())
    ref.box.extend(floats.tolist())
    ref.last_observed.extend(doubles.tolist())
    ours = packed(1, ids, "uint") + packed(4, floats, "float") + packed(9, doubles, "double")
    assert ours == ref.SerializeToString()
    assert packed(1, np.zeros(0, np.int64), "uint") == b""  # empty columns are omitted


def test_bad_inputs_raise():
    with pytest.raises(ValueError):
        packed(1, np.array([-1]), "uint")
    with pytest.raises(ValueError):
        varints(np.array([2**63], np.uint64))
    with pytest.raises(ValueError):
        packed(1, np.array([1]), "complex")
    np.testing.assert_array_equal(zigzag(np.array([0, -1, 1, -2, 2])), [0, 1, 2, 3, 4])


@pytest.mark.parametrize("top", [127, 128, 16383, 16384])
def test_every_varint_width_path_matches_protobuf(top):
    """One-byte, two-byte and general encoders, each at its boundaries."""
    values = np.concatenate(
        [[0, 1, top, top - 1], np.random.default_rng(top).integers(0, top, 500)]
    )
    ref = pb.Objects()
    ref.id.extend(values.tolist())
    for dtype in (np.int64, np.uint16 if top < 2**16 else np.int64, np.int32):
        assert packed(1, values.astype(dtype), "uint") == ref.SerializeToString()
