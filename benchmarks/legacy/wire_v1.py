"""The world-model wire format before issue #18 (benchmark reference only).

World-model wire format: the protobuf messages of ``world_model.proto`` (the one
schema; ``world_model_pb2.py`` is generated from it by ``make proto`` and checked in,
and a test regenerates it and compares bytes), and quantized waypoints.

Waypoints travel as centimetres relative to the object's position, second-differenced
along each path (smooth trajectories give small numbers), as int16 and
zlib-compressed in one bytes field; decoding restores them to within 0.5 cm.
Stationary objects carry no paths.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
from google.protobuf.message import DecodeError, Message

from conductor.core.contracts import Forecast, PredictionSource, Tracks, WorldModel
from conductor.core.errors import ConductorError
from legacy import world_model_v1_pb2 as world_model_pb2  # type: ignore[import-not-found]

WIRE_VERSION = 1
MESSAGES: dict[str, type[Message]] = {
    name: getattr(world_model_pb2, name)
    for name in ("PredictedPath", "PredictedObject", "Decision", "WorldModel")
}


class WireError(ConductorError, ValueError):
    """A world-model message could not be decoded."""


def _encode_paths(paths: np.ndarray) -> bytes:
    """(P, T, 2) metres relative to each object -> second-differenced int16 cm, zlib."""
    cm = np.round(paths * 100.0).astype(np.int64)
    first = np.diff(cm, axis=1, prepend=0)
    second = np.diff(first, axis=1, prepend=0)
    if second.size and (second.max() > 32767 or second.min() < -32768):
        raise WireError("a waypoint step is too large for the int16 encoding")
    return zlib.compress(second.astype("<i2").tobytes(), 6)


def _decode_paths(blob: bytes, count: int, steps: int) -> np.ndarray:
    try:
        raw = zlib.decompress(blob) if blob else b""
    except zlib.error as exc:
        raise WireError(f"corrupt paths ({exc})") from None
    if len(raw) != count * steps * 2 * 2:
        raise WireError(f"paths hold {len(raw)} bytes, expected {count * steps * 4}")
    second = np.frombuffer(raw, dtype="<i2").astype(np.int64).reshape(count, steps, 2)
    return np.cumsum(np.cumsum(second, axis=1), axis=1).astype(np.float64) / 100.0


@dataclass(frozen=True)
class Published:
    """A decoded world model: the contract plus the wire header fields."""

    world: WorldModel
    sequence: int
    scores: np.ndarray  # (M,) existence probabilities


def serialize(world: WorldModel, sequence: int, scores: np.ndarray | None = None) -> bytes:
    tracks, forecast = world.tracks, world.forecast
    if not np.array_equal(tracks.ids, forecast.track_ids):
        raise WireError("forecast and tracks must list the same objects in the same order")
    msg = MESSAGES["WorldModel"](
        version=WIRE_VERSION,
        sequence=sequence,
        t_represent=world.t_represent,
        t_publish=world.t_publish,
        time_step=forecast.dt,
        waypoints=forecast.trajectories.shape[2],
    )
    msg.decision.k_cav = world.k_cav
    msg.decision.selected_ids.extend(int(i) for i in world.selected_ids)
    rel = []
    for k in range(len(tracks)):
        obj = msg.objects.add(
            object_id=int(tracks.ids[k]),
            classification=int(tracks.labels[k]),
            existence_probability=float(scores[k]) if scores is not None else 1.0,
            position_variance=float(tracks.position_var[k]),
            age=int(tracks.ages[k]),
            hits=int(tracks.hits[k]),
            last_observed=float(tracks.last_observed[k]),
            prediction_source=int(forecast.source[k]),
        )
        obj.box.extend(tracks.boxes[k].tolist())
        obj.velocity.extend(tracks.velocities[k].tolist())
        if forecast.source[k] == PredictionSource.STATIONARY:
            continue
        probs = forecast.probabilities[k]
        for j in range(len(probs)):
            if probs[j] <= 0 or not np.all(np.isfinite(forecast.trajectories[k, j])):
                continue  # padding of single-mode forecasts
            obj.predicted_paths.add(confidence=float(probs[j]))
            rel.append(forecast.trajectories[k, j] - tracks.boxes[k, :2])
    steps = forecast.trajectories.shape[2]
    msg.paths_cm = _encode_paths(np.asarray(rel).reshape(-1, steps, 2))
    return msg.SerializeToString()


def deserialize(data: bytes, max_modes: int = 6) -> Published:
    msg = MESSAGES["WorldModel"]()
    try:
        msg.ParseFromString(data)
    except DecodeError as exc:
        raise WireError(f"not a world model ({exc})") from None
    if msg.version != WIRE_VERSION:
        raise WireError(f"unsupported world-model version {msg.version}")
    m, steps = len(msg.objects), int(msg.waypoints)
    n_paths = sum(len(o.predicted_paths) for o in msg.objects)
    paths = _decode_paths(msg.paths_cm, n_paths, steps)
    boxes = np.array([list(o.box) for o in msg.objects], np.float32).reshape(m, 7)
    traj = np.full((m, max_modes, steps, 2), np.nan, np.float32)
    probs = np.zeros((m, max_modes), np.float32)
    k_path = 0
    for i, o in enumerate(msg.objects):
        if o.prediction_source == PredictionSource.STATIONARY or not o.predicted_paths:
            traj[i, 0] = boxes[i, :2]
            probs[i, 0] = 1.0
            continue
        for j, p in enumerate(o.predicted_paths):
            if j < max_modes:
                traj[i, j] = paths[k_path] + boxes[i, :2]
                probs[i, j] = p.confidence
            k_path += 1
    # Unused mode slots repeat the most probable path with probability 0.
    for i in range(m):
        for j in range(max_modes):
            if np.isnan(traj[i, j, 0, 0]):
                traj[i, j] = traj[i, 0]
    tracks = Tracks(
        ids=np.array([o.object_id for o in msg.objects], np.int64),
        boxes=boxes,
        velocities=np.array([list(o.velocity) for o in msg.objects], np.float32).reshape(m, 3),
        position_var=np.array([o.position_variance for o in msg.objects], np.float32),
        ages=np.array([o.age for o in msg.objects], np.int32),
        hits=np.array([o.hits for o in msg.objects], np.int32),
        last_observed=np.array([o.last_observed for o in msg.objects], np.float64),
        labels=np.array([o.classification for o in msg.objects], np.int8),
    )
    forecast = Forecast(
        tracks.ids.copy(),
        traj,
        probs,
        np.array([o.prediction_source for o in msg.objects], np.int8),
        t_origin=msg.t_represent,
        dt=float(msg.time_step) or 0.1,
    )
    world = WorldModel(
        msg.t_represent,
        msg.t_publish,
        tracks,
        forecast,
        msg.decision.k_cav,
        np.array(list(msg.decision.selected_ids), np.int64),
    )
    return Published(
        world,
        int(msg.sequence),
        np.array([o.existence_probability for o in msg.objects], np.float32),
    )
