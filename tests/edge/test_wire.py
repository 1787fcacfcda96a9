import json
import re
import subprocess
import sys
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import zstandard
from grpc_tools import protoc

from conductor.core.contracts import Forecast, PredictionSource, Tracks, WorldModel
from conductor.edge import wire


def _world(m=60, seed=0):
    rng = np.random.default_rng(seed)
    boxes = np.zeros((m, 7), np.float32)
    boxes[:, :2] = rng.uniform(-60, 60, (m, 2))
    boxes[:, 2:6] = (0.8, 4.5, 1.9, 1.6)
    boxes[:, 6] = rng.uniform(-np.pi, np.pi, m)
    speed = np.where(np.arange(m) % 2 == 0, rng.uniform(3, 14, m), 0.0)
    vel = np.zeros((m, 3), np.float32)
    vel[:, 0] = speed * np.cos(boxes[:, 6])
    vel[:, 1] = speed * np.sin(boxes[:, 6])
    tracks = Tracks(
        np.arange(1, m + 1, dtype=np.int64),
        boxes,
        vel,
        np.full(m, 0.3, np.float32),
        np.full(m, 12, np.int32),
        np.full(m, 10, np.int32),
        np.full(m, 4.9),
        np.zeros(m, np.int8),
    )
    t = np.arange(1, 51) * 0.1
    traj = np.zeros((m, 6, 50, 2), np.float32)
    for j in range(6):
        turn = (j - 2.5) * 0.02
        heading = boxes[:, 6, None] + turn * t[None] * 10
        traj[:, j, :, 0] = boxes[:, None, 0] + np.cumsum(speed[:, None] * np.cos(heading) * 0.1, 1)
        traj[:, j, :, 1] = boxes[:, None, 1] + np.cumsum(speed[:, None] * np.sin(heading) * 0.1, 1)
    source = np.where(speed > 0, PredictionSource.FRESH, PredictionSource.STATIONARY).astype(
        np.int8
    )
    probs = np.full((m, 6), 1 / 6, np.float32)
    forecast = Forecast(tracks.ids.copy(), traj, probs, source, t_origin=5.0)
    return WorldModel(5.0, 5.12, tracks, forecast, 2, np.array([0, 1001, 1002], np.int64))


def test_round_trip_and_size_at_60_tracks():
    world = _world()
    data = wire.serialize(world, sequence=7)
    assert len(data) <= 13 * 1024
    back = wire.deserialize(data)
    assert back.sequence == 7 and back.world.k_cav == 2
    np.testing.assert_array_equal(back.world.selected_ids, world.selected_ids)
    np.testing.assert_allclose(back.world.tracks.boxes, world.tracks.boxes)
    np.testing.assert_array_equal(back.world.tracks.ids, world.tracks.ids)
    np.testing.assert_array_equal(back.world.forecast.source, world.forecast.source)
    moving = world.forecast.source == PredictionSource.FRESH
    np.testing.assert_allclose(
        back.world.forecast.trajectories[moving], world.forecast.trajectories[moving], atol=0.006
    )
    np.testing.assert_allclose(back.world.forecast.probabilities[moving], 1 / 6, rtol=1e-6)
    # Stationary objects carry no paths: they come back standing still.
    still = ~moving
    np.testing.assert_allclose(
        back.world.forecast.trajectories[still, 0],
        np.repeat(world.tracks.boxes[still, None, :2], 50, 1),
    )


def test_the_tracks_confidence_is_the_existence_probability_both_ways():
    world = _world(m=4)
    fields = {f: getattr(world.tracks, f) for f in world.tracks.__dataclass_fields__}
    scores = np.array([0.2, 0.9, 0.55, 1.0], np.float32)
    tracks = Tracks(**{**fields, "scores": scores})
    scored = WorldModel(
        world.t_represent, world.t_publish, tracks, world.forecast, world.k_cav,
        world.selected_ids,
    )  # fmt: skip
    back = wire.deserialize(wire.serialize(scored, sequence=1))
    np.testing.assert_allclose(back.scores, scores, atol=1e-6)
    np.testing.assert_allclose(back.world.tracks.scores, scores, atol=1e-6)
    # scores given to serialize win; without either every object exists
    given = wire.deserialize(wire.serialize(scored, 2, np.full(4, 0.7, np.float32)))
    np.testing.assert_allclose(given.world.tracks.scores, 0.7, atol=1e-6)
    plain = wire.deserialize(wire.serialize(world, sequence=3))
    np.testing.assert_allclose(plain.world.tracks.scores, 1.0)


def test_single_mode_rows_come_back_padded_with_their_one_path():
    world = _world(4)
    f = world.forecast
    probs = np.zeros_like(f.probabilities)
    probs[:, 0] = 1.0
    source = np.full(4, PredictionSource.LINEAR, np.int8)
    world = replace(world, forecast=replace(f, probabilities=probs, source=source))
    back = wire.deserialize(wire.serialize(world, 1)).world.forecast
    np.testing.assert_array_equal(back.probabilities, probs)
    for j in range(6):
        np.testing.assert_allclose(back.trajectories[:, j], f.trajectories[:, 0], atol=0.006)


def _raw(world, **edits):
    """The inflated message of ``world`` with header fields edited, re-compressed."""
    msg = wire.MESSAGES["WorldModel"]()
    msg.ParseFromString(wire.inflate(wire.serialize(world, 1)))
    for path, value in edits.items():
        target = msg
        *parents, leaf = path.split(".")
        for name in parents:
            target = getattr(target, name)
        field = getattr(target, leaf)
        if hasattr(field, "extend"):
            del field[:]
            field.extend(value)
        else:
            setattr(target, leaf, value)
    return wire.compress(msg.SerializeToString())


@pytest.mark.parametrize(
    "edits, fragment",
    [
        ({"version": 9}, "version"),
        ({"t_represent": float("nan")}, "non-finite"),
        ({"t_publish": 1.0}, "t_publish"),
        ({"time_step": 0.0}, "time_step"),
        ({"waypoints": 0}, "waypoints"),
        ({"waypoints": 2**32 - 1}, "waypoints"),
        ({"objects.existence_probability": [1.5] * 5}, "existence"),
        ({"objects.existence_probability": [float("nan")] * 5}, "existence"),
        ({"objects.classification": [128] * 5}, "class"),
        ({"objects.prediction_source": [128] * 5}, "source"),
        ({"objects.id": [1, 1, 2, 3, 4]}, "unique"),
        ({"objects.age": [-1] * 5}, "negative"),
        ({"objects.box": [0.0] * 6}, "box"),
        ({"objects.velocity": [0.0] * 2}, "velocity"),
        ({"objects.path_count": [7] * 5}, "paths"),
        ({"objects.path_count": [1] * 5}, "stationary|entries"),
        ({"paths.confidence": [0.9] * 18}, "confidence"),
        ({"paths.xy_cm": [0] * 10}, "xy_cm"),
        ({"decision.k_cav": -1}, "k_cav"),
        ({"resolution_cm": 101}, "resolution"),
        ({"decision.selected_ids": [0, 0, 1]}, "repeat"),
        ({"decision.next_selected_ids": [1001, 1001]}, "next-selected"),
        ({"decision.next_selected_ids": [-3]}, "next-selected"),
    ],
)
def test_invalid_contents_are_wire_errors(edits, fragment):
    with pytest.raises(wire.WireError, match=fragment):
        wire.deserialize(_raw(_world(5), **edits))


def _zstd(raw: bytes, **options) -> bytes:
    return zstandard.ZstdCompressor(level=1, **options).compress(raw)


def test_corrupt_oversized_or_foreign_bytes():
    good = wire.serialize(_world(5), 1)
    raw = wire.inflate(good)
    lying = bytearray(_zstd(bytes(range(256)) * 8))  # declares 2048 bytes of content
    lying[6:8] = (1000 - 256).to_bytes(2, "little")  # now declares 1000
    for bad, fragment in [
        (b"\xff\xff\xff garbage", "neither"),
        (good[:-3], "truncated"),
        (good + b"tail", "trailing"),
        (good + good, "trailing"),
        (_zstd(b"\xff\xff\xff garbage"), "not a world model"),
        (bytes(2 << 20), "exceeds"),
        (_zstd(bytes(3 << 20)), "inflates past"),
        (_zstd(raw, write_content_size=False), "inflates past"),  # size unknown
        (bytes(lying), "corrupt"),
        (wire.ZSTD_MAGIC + b"\x00", "zstd"),
        (zlib.compress(raw)[:-3], "truncated|zlib"),
        (zlib.compress(raw) + b"tail", "trailing"),
        (zlib.compress(b"\xff\xff\xff garbage"), "not a world model"),
        (zlib.compress(bytes(3 << 20), 9), "inflates past"),
        ("text", "bytes"),
    ]:
        with pytest.raises(wire.WireError, match=fragment):
            wire.deserialize(bad)  # type: ignore[arg-type]
    limits = wire.WireLimits(max_objects=4)
    with pytest.raises(wire.WireError, match="objects exceed"):
        wire.deserialize(good, limits)


@pytest.mark.parametrize("compression", ["zstd", "zlib"])
@pytest.mark.parametrize("resolution", [1, 5])
def test_every_format_reads_back_within_half_a_unit(compression, resolution):
    world = _world(20, seed=4)
    fmt = wire.WireFormat(compression, resolution_cm=resolution)
    data = wire.serialize(world, 3, fmt=fmt)
    back = wire.deserialize(data).world.forecast
    moving = world.forecast.source == PredictionSource.FRESH
    err = np.abs(back.trajectories[moving] - world.forecast.trajectories[moving]).max()
    assert err <= resolution / 200 + 1e-5
    assert resolution == 1 or err > 0.005  # the coarser unit is really used
    if resolution == 1:  # the messages of yesterday's v2 (no resolution_cm) read as 1 cm
        msg = wire.MESSAGES["WorldModel"]()
        msg.ParseFromString(wire.inflate(data))
        msg.ClearField("resolution_cm")
        old = wire.deserialize(zlib.compress(msg.SerializeToString())).world.forecast
        np.testing.assert_array_equal(old.trajectories, back.trajectories)


def _bomb(**columns) -> bytes:
    msg = wire.MESSAGES["WorldModel"](version=2, waypoints=50, time_step=0.1)
    for path, count in columns.items():
        section, name = path.split(".")
        getattr(getattr(msg, section), name).extend([0] * count)
    return wire.compress(msg.SerializeToString())


@pytest.mark.parametrize(
    "columns, fragment",
    [
        ({"paths.xy_cm": 1_000_000}, "paths take"),  # 1 MB inflated from 67 bytes
        ({"objects.id": 1_000_000}, "field 8 takes"),
        ({"decision.selected_ids": 1_000_000}, "field 7 takes"),
    ],
)
def test_columns_larger_than_the_limits_allow_are_refused_before_parsing(columns, fragment):
    """Parsing costs per value: a column may only be as long as the limits (and, for
    the paths, the objects' declared path counts) allow."""
    with pytest.raises(wire.WireError, match=fragment):
        wire.deserialize(_bomb(**columns))


def test_paths_longer_than_the_objects_declare_are_refused_before_parsing():
    raw = wire.inflate(wire.serialize(_world(3), 1))  # 2 moving objects, 12 paths
    extra = wire.MESSAGES["WorldModel"]()
    extra.paths.xy_cm.extend([0] * 20_000)
    with pytest.raises(wire.WireError, match="paths take"):
        wire.deserialize(wire.compress(raw + extra.SerializeToString()))


def test_more_top_level_fields_than_an_honest_message_has_are_refused():
    raw = wire.inflate(wire.serialize(_world(3), 1))
    with pytest.raises(wire.WireError, match="top-level fields"):
        wire.deserialize(wire.compress(raw + b"\x08\x02" * 100))  # version, 100 times
    junk_and_reasons = [
        (b"\x0b", "wire type"),
        (b"\x00\x01", "field number 0"),
        (b"\x4a\xff\x01", "truncated"),
        (b"\x08" + b"\xff" * 11, "varint"),
    ]
    for junk, fragment in junk_and_reasons:
        with pytest.raises(wire.WireError, match=fragment):
            wire.deserialize(wire.compress(raw + junk))


def test_bad_formats_are_refused():
    for kwargs in ({"compression": "lz4"}, {"level": 0}, {"compression": "zlib", "level": 10},
                   {"resolution_cm": 0}, {"resolution_cm": 1.5}):  # fmt: skip
        with pytest.raises(wire.WireError):
            wire.WireFormat(**kwargs)


def test_a_client_with_only_protoc_generated_code_reads_everything(tmp_path):
    """Decode with classes protoc makes from the shipped .proto, in a process that
    never imports conductor, and compare with wire.deserialize."""
    src = Path(wire.__file__).parents[2]
    proto = "conductor/edge/world_model.proto"
    assert protoc.main(["protoc", f"-I{src}", f"--python_out={tmp_path}", proto]) == 0
    world = _world(12, seed=3)
    scores = np.linspace(0.1, 0.9, 12, dtype=np.float32)
    for fmt in (wire.WireFormat(), wire.WireFormat("zlib", level=6)):
        _compare_with_a_protoc_client(tmp_path, wire.serialize(world, 42, scores, fmt))


def _compare_with_a_protoc_client(tmp_path, data):
    (tmp_path / "wm.bin").write_bytes(data)
    client = """
import json, sys, zlib
import zstandard
from itertools import accumulate
sys.path.insert(0, sys.argv[1])
from conductor.edge import world_model_pb2 as pb
assert "conductor.core" not in sys.modules
msg = pb.WorldModel()
data = open(sys.argv[2], "rb").read()
if data[:4] == bytes.fromhex("28b52ffd"):
    data = zstandard.ZstdDecompressor().decompress(data)
else:
    data = zlib.decompress(data)
msg.ParseFromString(data)
o, p, T = msg.objects, msg.paths, msg.waypoints
paths, k = [], 0
for i in range(len(o.id)):
    mine = []
    for _ in range(o.path_count[i]):
        d = p.xy_cm[2 * T * k : 2 * T * (k + 1)]
        unit = (msg.resolution_cm or 1) / 100
        xs = list(accumulate(accumulate(d[0::2])))
        ys = list(accumulate(accumulate(d[1::2])))
        mine.append([p.confidence[k], [[o.box[7 * i] + x * unit, o.box[7 * i + 1] + y * unit]
                                       for x, y in zip(xs, ys)]])
        k += 1
    paths.append(mine)
print(json.dumps({"seq": msg.sequence, "ids": list(o.id), "box": list(o.box),
                  "existence": list(o.existence_probability), "paths": paths,
                  "source": list(o.prediction_source),
                  "selected": list(msg.decision.selected_ids)}))
"""
    out = subprocess.run(
        [sys.executable, "-c", client, str(tmp_path), str(tmp_path / "wm.bin")],
        capture_output=True, text=True, check=True, env={"PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    theirs = json.loads(out.stdout)
    ours = wire.deserialize(data)
    assert theirs["seq"] == ours.sequence == 42
    np.testing.assert_array_equal(theirs["ids"], ours.world.tracks.ids)
    np.testing.assert_allclose(np.reshape(theirs["box"], (-1, 7)), ours.world.tracks.boxes)
    np.testing.assert_allclose(theirs["existence"], ours.scores)
    np.testing.assert_array_equal(theirs["source"], ours.world.forecast.source)
    np.testing.assert_array_equal(theirs["selected"], ours.world.selected_ids)
    for i, mine in enumerate(theirs["paths"]):
        for j, (conf, xy) in enumerate(mine):
            assert conf == pytest.approx(float(ours.world.forecast.probabilities[i, j]))
            np.testing.assert_allclose(xy, ours.world.forecast.trajectories[i, j], atol=1e-4)
    assert sum(len(m) for m in theirs["paths"]) == 6 * 6  # six moving objects, six modes


def test_the_checked_in_module_is_what_protoc_makes_of_the_proto_file(tmp_path):
    """world_model_pb2.py(i) regenerated from world_model.proto are byte-identical."""
    src = Path(wire.__file__).parents[2]
    proto = "conductor/edge/world_model.proto"
    args = ["protoc", f"-I{src}", f"--python_out={tmp_path}", f"--pyi_out={tmp_path}", proto]
    assert protoc.main(args) == 0
    for suffix in (".py", ".pyi"):
        name = f"conductor/edge/world_model_pb2{suffix}"
        assert (tmp_path / name).read_bytes() == (src / name).read_bytes(), name
    # And the wire layer uses those classes: every declared field is on the message.
    fields = {f.name for f in wire.MESSAGES["WorldModel"].DESCRIPTOR.fields}
    text = (src / proto).read_text()
    body = re.search(r"message WorldModel \{(.*?)\n\}", text, re.S).group(1)
    assert fields == set(re.findall(r"(\w+)\s*=\s*\d+;", body))


def test_the_next_selected_ids_of_the_selective_uplink_round_trip():
    w = _world(3)
    asked = replace(w, next_selected_ids=np.array([1003, 1001], np.int64))
    got = wire.deserialize(wire.serialize(asked, 4)).world
    assert got.next_selected_ids.tolist() == [1003, 1001]
    assert wire.deserialize(wire.serialize(w, 4)).world.next_selected_ids.size == 0


def test_the_header_reader_matches_the_full_decode_and_refuses_garbage():
    w = replace(_world(40), next_selected_ids=np.array([1002], np.int64))
    data = wire.serialize(w, 17)
    head = wire.read_header(data)
    full = wire.deserialize(data)
    assert head.sequence == full.sequence == 17 and head.k_cav == 2
    assert head.t_represent == full.world.t_represent
    assert head.selected_ids.tolist() == [0, 1001, 1002] and head.next_selected_ids.tolist() == [
        1002
    ]
    for bad in (b"", b"\x28\xb5\x2f\xfd" + bytes(20), data[:-4]):
        with pytest.raises(wire.WireError):
            wire.read_header(bad)
