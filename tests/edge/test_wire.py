import re
from pathlib import Path

import numpy as np
import pytest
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
    return WorldModel(5.0, 5.12, tracks, forecast, 4, np.array([0, 1001, 1002], np.int64))


def test_round_trip_and_size_at_60_tracks():
    world = _world()
    data = wire.serialize(world, sequence=7)
    assert len(data) <= 16 * 1024
    back = wire.deserialize(data)
    assert back.sequence == 7 and back.world.k_cav == 4
    np.testing.assert_array_equal(back.world.selected_ids, world.selected_ids)
    np.testing.assert_allclose(back.world.tracks.boxes, world.tracks.boxes)
    moving = world.forecast.source == PredictionSource.FRESH
    np.testing.assert_allclose(
        back.world.forecast.trajectories[moving], world.forecast.trajectories[moving], atol=0.006
    )
    # Stationary objects carry no paths: they come back standing still.
    still = ~moving
    np.testing.assert_allclose(
        back.world.forecast.trajectories[still, 0],
        np.repeat(world.tracks.boxes[still, None, :2], 50, 1),
    )


def test_corrupt_or_foreign_bytes():
    with pytest.raises(wire.WireError):
        wire.deserialize(b"\xff\xff\xff garbage")
    data = bytearray(wire.serialize(_world(5), 1))
    msg = wire.MESSAGES["WorldModel"]()
    msg.ParseFromString(bytes(data))
    msg.paths_cm = b"not zlib"
    with pytest.raises(wire.WireError, match="corrupt"):
        wire.deserialize(msg.SerializeToString())
    msg.version = 9
    with pytest.raises(wire.WireError, match="version"):
        wire.deserialize(msg.SerializeToString())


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
