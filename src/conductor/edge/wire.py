"""World-model wire format: ``world_model.proto`` (the one schema), zlib-compressed.

``serialize`` writes the small header fields through the generated class and the
columns (objects, paths) as packed protobuf fields encoded in bulk
(:mod:`conductor.edge.protowire`), then compresses the message as one zlib stream.
Any protobuf client reads it: decompress, parse with classes generated from the
``.proto``; every field is declared there, paths as packed ``sint32`` centimetre
second differences (restored to within 0.5 cm).

``deserialize`` assumes hostile input: it bounds the compressed and the inflated
size before parsing, checks every count against :class:`WireLimits` before
allocating, validates every value (finite times and numbers, probabilities in
[0, 1], known classes and sources, unique non-negative ids, non-negative counts,
consistent column lengths) and maps every failure to :class:`WireError`.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
from google.protobuf.message import Message

from conductor.core.contracts import (
    Forecast,
    ObjectClass,
    PredictionSource,
    Tracks,
    WorldModel,
)
from conductor.core.errors import ConductorError
from conductor.edge import world_model_pb2
from conductor.edge.protowire import length_delimited, packed

WIRE_VERSION = 2
MESSAGES: dict[str, type[Message]] = {
    name: getattr(world_model_pb2, name) for name in ("Decision", "Objects", "Paths", "WorldModel")
}
_OBJECTS_FIELD, _PATHS_FIELD = 8, 9
_CLASSES = (min(ObjectClass), max(ObjectClass))  # both enums are contiguous
_SOURCES = (min(PredictionSource), max(PredictionSource))


class WireError(ConductorError, ValueError):
    """A world-model message could not be decoded (or a world model not encoded)."""


@dataclass(frozen=True)
class WireLimits:
    """What a reader accepts. The defaults bound a decode's peak memory to a few MB."""

    max_bytes: int = 1 << 20  # compressed, and again inflated
    max_objects: int = 512
    max_modes: int = 6
    max_waypoints: int = 80
    max_selected: int = 256


@dataclass(frozen=True)
class Published:
    """A decoded world model: the contract plus the wire header fields."""

    world: WorldModel
    sequence: int
    scores: np.ndarray  # (M,) existence probabilities


def _second_differences(cm: np.ndarray) -> np.ndarray:
    """(P, T, 2) -> d[0] = p[0], d[1] = p[1] - 2 p[0], d[k] = p[k] - 2 p[k-1] + p[k-2]."""
    out = cm.copy()
    out[:, 1:] -= 2 * cm[:, :-1]
    out[:, 2:] += cm[:, :-2]
    return out


def serialize(
    world: WorldModel, sequence: int, scores: np.ndarray | None = None, level: int = 1
) -> bytes:
    """The bytes of one world model (``level``: zlib's, 1 fastest … 9 smallest)."""
    tracks, forecast = world.tracks, world.forecast
    m = len(tracks)
    if not np.array_equal(tracks.ids, forecast.track_ids):
        raise WireError("forecast and tracks must list the same objects in the same order")
    if m and (tracks.ids.min() < 0 or tracks.ages.min() < 0 or tracks.hits.min() < 0):
        raise WireError("track ids, ages and hits must be non-negative")
    if sequence < 0:
        raise WireError(f"sequence must be non-negative, got {sequence}")
    if len(world.selected_ids) != world.k_cav + 1:
        raise WireError(f"k_cav {world.k_cav} with {len(world.selected_ids)} selected ids")
    existence = np.ones(m, np.float32) if scores is None else np.asarray(scores, np.float32)
    head = world_model_pb2.WorldModel(
        version=WIRE_VERSION,
        sequence=sequence,
        t_represent=world.t_represent,
        t_publish=world.t_publish,
        time_step=forecast.dt,
        waypoints=forecast.trajectories.shape[2],
    )
    head.decision.k_cav = world.k_cav
    head.decision.selected_ids.extend(world.selected_ids.tolist())
    traj, probs = forecast.trajectories, forecast.probabilities
    keep = (probs > 0) & np.isfinite(traj).all(axis=(2, 3))  # padding of single-mode rows
    keep &= (forecast.source != PredictionSource.STATIONARY)[:, None]
    rows = np.nonzero(keep)[0]  # object of each path, object then mode order
    rel = traj[keep].astype(np.float64) - tracks.boxes[rows, None, :2]
    second = _second_differences(np.round(rel * 100.0).astype(np.int64))
    if second.size and np.abs(second).max() >= 2**31:
        raise WireError("a waypoint lies too far for the sint32 centimetre encoding")
    objects = b"".join(
        (
            packed(1, tracks.ids, "uint"),
            packed(2, tracks.labels, "uint"),
            packed(3, existence, "float"),
            packed(4, tracks.boxes.ravel(), "float"),
            packed(5, tracks.velocities.ravel(), "float"),
            packed(6, tracks.position_var, "float"),
            packed(7, tracks.ages, "uint"),
            packed(8, tracks.hits, "uint"),
            packed(9, tracks.last_observed, "double"),
            packed(10, forecast.source, "uint"),
            packed(11, keep.sum(axis=1), "uint"),
        )
    )
    paths = packed(1, probs[keep], "float") + packed(2, second.ravel(), "sint")
    message = (
        head.SerializeToString()
        + length_delimited(_OBJECTS_FIELD, objects)
        + length_delimited(_PATHS_FIELD, paths)
    )
    return zlib.compress(message, level)


def _inflate(data: bytes, limit: int) -> bytes:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(f"a world model is bytes, got {type(data).__name__}")
    if len(data) > limit:
        raise WireError(f"message of {len(data)} bytes exceeds the {limit}-byte limit")
    try:
        inflater = zlib.decompressobj()
        raw = inflater.decompress(data, limit + 1)
    except zlib.error as exc:
        raise WireError(f"not a zlib stream ({exc})") from None
    if len(raw) > limit or inflater.unconsumed_tail:
        raise WireError(f"message inflates past the {limit}-byte limit")
    if not inflater.eof:
        raise WireError("truncated message (the zlib stream does not end)")
    if inflater.unused_data:
        raise WireError(f"{len(inflater.unused_data)} bytes of trailing data after the message")
    return raw


def _column(values, dtype, length: int, name: str) -> np.ndarray:
    if len(values) != length:
        raise WireError(f"{name} has {len(values)} entries, expected {length}")
    return np.array(values, dtype)


def _within(a: np.ndarray, lo: float, hi: float) -> bool:
    """Every value in [lo, hi] (False for NaN)."""
    return not a.size or bool(a.min() >= lo and a.max() <= hi)


def _require(ok: bool, what: str) -> None:
    if not ok:
        raise WireError(what)


def deserialize(data: bytes, limits: WireLimits = WireLimits()) -> Published:
    """Inverse of :func:`serialize`; raises :class:`WireError` on anything else."""
    msg = world_model_pb2.WorldModel()
    try:
        msg.ParseFromString(_inflate(data, limits.max_bytes))
    except WireError:
        raise
    except Exception as exc:  # DecodeError, and anything else the parser raises
        raise WireError(f"not a world model ({type(exc).__name__}: {exc})") from None
    _require(msg.version == WIRE_VERSION, f"unsupported world-model version {msg.version}")
    o, p = msg.objects, msg.paths
    m, steps = len(o.id), int(msg.waypoints)
    _require(m <= limits.max_objects, f"{m} objects exceed the limit of {limits.max_objects}")
    _require(1 <= steps <= limits.max_waypoints, f"{steps} waypoints per path")
    t_rep, t_pub, dt = float(msg.t_represent), float(msg.t_publish), float(msg.time_step)
    _require(bool(np.isfinite([t_rep, t_pub, dt]).all()), "non-finite time in the header")
    _require(t_pub >= t_rep and 0 < dt <= 10.0, "inconsistent t_publish / time_step")
    ids = _column(o.id, np.int64, m, "id")
    labels = _column(o.classification, np.int64, m, "classification")
    existence = _column(o.existence_probability, np.float32, m, "existence_probability")
    boxes = _column(o.box, np.float32, 7 * m, "box").reshape(m, 7)
    velocity = _column(o.velocity, np.float32, 3 * m, "velocity").reshape(m, 3)
    variance = _column(o.position_variance, np.float32, m, "position_variance")
    ages = _column(o.age, np.int64, m, "age")
    hits = _column(o.hits, np.int64, m, "hits")
    last_observed = _column(o.last_observed, np.float64, m, "last_observed")
    source = _column(o.prediction_source, np.int64, m, "prediction_source")
    counts = _column(o.path_count, np.int64, m, "path_count")
    _require(np.unique(ids).size == m and _within(ids, 0, 2**63 - 1), "object ids not unique, >= 0")
    _require(_within(labels, *_CLASSES), "unknown object class")
    _require(_within(source, *_SOURCES), "unknown prediction source")
    _require(bool((ages >= 0).all() and (hits >= 0).all()), "negative age or hits")
    for name, a in (("box", boxes), ("velocity", velocity), ("last_observed", last_observed)):
        _require(bool(np.isfinite(a).all()), f"non-finite {name}")
    _require(_within(existence, 0.0, 1.0), "existence outside [0, 1]")
    _require(bool((variance >= 0).all() and np.isfinite(variance).all()), "bad variance")
    still = source == PredictionSource.STATIONARY
    _require(bool((counts <= limits.max_modes).all()), f"more than {limits.max_modes} paths")
    _require(bool((counts[still] == 0).all()), "a stationary object carries paths")
    n_paths = int(counts.sum())
    confidence = _column(p.confidence, np.float32, n_paths, "confidence")
    _require(_within(confidence, 0.0, 1.0), "confidence outside [0, 1]")
    second = _column(p.xy_cm, np.int64, n_paths * steps * 2, "xy_cm")
    k_cav = int(msg.decision.k_cav)
    selected = np.array(msg.decision.selected_ids, np.int64)
    _require(
        0 <= k_cav < limits.max_selected and len(selected) == k_cav + 1,
        f"k_cav {k_cav} with {len(selected)} selected ids",
    )
    _require(np.unique(selected).size == len(selected), "selected ids repeat")
    # Paths back in metres, into (M, modes, T, 2) with the unused modes repeating mode 0.
    rows = np.repeat(np.arange(m), counts)
    mode = np.arange(n_paths) - np.repeat(np.cumsum(counts) - counts, counts)
    cm = np.cumsum(np.cumsum(second.reshape(n_paths, steps, 2), axis=1), axis=1)
    traj = np.empty((m, limits.max_modes, steps, 2), np.float32)
    probs = np.zeros((m, limits.max_modes), np.float32)
    traj[:, 0] = boxes[:, None, :2]
    probs[counts == 0, 0] = 1.0
    traj[rows, mode] = cm / 100.0 + boxes[rows, None, :2]
    probs[rows, mode] = confidence
    sums = np.bincount(rows, weights=confidence, minlength=m)
    _require(bool((sums <= 1.0 + 1e-3).all()), "an object's path confidences exceed 1")
    for j in range(1, limits.max_modes):
        unused = counts <= j
        traj[unused, j] = traj[unused, 0]
    try:
        tracks = Tracks(
            ids, boxes, velocity, variance, ages.astype(np.int32), hits.astype(np.int32),
            last_observed, labels.astype(np.int8),
        )  # fmt: skip
        forecast = Forecast(ids.copy(), traj, probs, source.astype(np.int8), t_rep, dt)
        world = WorldModel(t_rep, t_pub, tracks, forecast, k_cav, selected)
    except ConductorError as exc:
        raise WireError(f"invalid world model: {exc}") from None
    return Published(world, int(msg.sequence), existence)
