"""World-model wire format: ``world_model.proto`` (the one schema), compressed.

``serialize`` writes the small header fields through the generated class and the
columns (objects, paths) as packed protobuf fields encoded in bulk
(:mod:`conductor.edge.protowire`), then compresses the message as one Zstandard
frame (the default: several times faster than zlib and a little smaller) or one
zlib stream (:class:`WireFormat`). Any protobuf client reads it: decompress (the
first bytes tell which), parse with classes generated from the ``.proto``; every
field is declared there, paths as packed ``sint32`` second differences of whole
``resolution_cm`` units (restored to within half a unit).

``deserialize`` assumes hostile input: it bounds the compressed and the inflated
size before inflating, checks every count against :class:`WireLimits` before
allocating, validates every value (finite times and numbers, probabilities in
[0, 1], known classes and sources, unique non-negative ids, non-negative counts,
consistent column lengths) and maps every failure to :class:`WireError`.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from functools import cache

import numpy as np
import zstandard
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
from conductor.edge.protowire import field_spans, length_delimited, packed

WIRE_VERSION = 2
MESSAGES: dict[str, type[Message]] = {
    name: getattr(world_model_pb2, name) for name in ("Decision", "Objects", "Paths", "WorldModel")
}
_DECISION_FIELD, _OBJECTS_FIELD, _PATHS_FIELD = 7, 8, 9
_MAX_FIELDS = 64  # top-level fields of a message (an honest one has at most 10)
# Most bytes one object takes in Objects: 4 varints of up to 10 bytes (int64 and
# negative int32), 3 of up to 5, 12 floats, 1 double, and room for repeated headers.
_OBJECT_BYTES = 4 * 10 + 3 * 5 + 12 * 4 + 8 + 17
_SINT32_BYTES = 5
# Both enums are contiguous; plain ints (numpy compares IntEnum members slowly).
_CLASSES = (int(min(ObjectClass)), int(max(ObjectClass)))
_SOURCES = (int(min(PredictionSource)), int(max(PredictionSource)))
_STATIONARY = int(PredictionSource.STATIONARY)
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
COMPRESSIONS = {"zstd": (1, 19), "zlib": (0, 9)}  # name: (lowest, highest level)
MAX_RESOLUTION_CM = 100


class WireError(ConductorError, ValueError):
    """A world-model message could not be decoded (or a world model not encoded)."""


@dataclass(frozen=True)
class WireFormat:
    """How the edge writes a world model. Readers need no setting: the compression
    is recognised from the first bytes, the resolution is in the header.

    ``resolution_cm``: the unit of the path waypoints; a waypoint comes back within
    half of it. 1 cm is far below any forecast's error; a coarser unit trades that
    for bytes on jittery forecasts (docs/benchmarks.md, "World-model wire").
    """

    compression: str = "zstd"  # or "zlib" (stdlib only, ~4x slower to write)
    level: int = 1  # the codec's own level; 1 is its fastest
    resolution_cm: int = 1

    def __post_init__(self) -> None:
        if self.compression not in COMPRESSIONS:
            raise WireError(f"unknown compression {self.compression!r}: {sorted(COMPRESSIONS)}")
        lo, hi = COMPRESSIONS[self.compression]
        if not (isinstance(self.level, int) and lo <= self.level <= hi):
            raise WireError(f"{self.compression} level must be in [{lo}, {hi}], got {self.level}")
        unit = self.resolution_cm
        if not (isinstance(unit, int) and 1 <= unit <= MAX_RESOLUTION_CM):
            raise WireError(f"resolution_cm must be in [1, {MAX_RESOLUTION_CM}]")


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


def _second_differences(units: np.ndarray) -> np.ndarray:
    """(P, 2T) interleaved x, y -> d[0] = p[0], d[1] = p[1] - 2 p[0],
    d[k] = p[k] - 2 p[k-1] + p[k-2], per coordinate."""
    out = units.copy()
    out[:, 2:] -= units[:, :-2]
    out[:, 2:] -= units[:, :-2]
    out[:, 4:] += units[:, :-4]
    return out


def _box_centres(boxes: np.ndarray, rows: np.ndarray, steps: int) -> np.ndarray:
    """(P, 2T): the box centre of each path's object, once per waypoint. (A repeat and
    a flat add are several times faster than broadcasting a (P, 1, 2) offset.)"""
    return np.repeat(boxes[:, :2].take(rows, axis=0), steps, axis=0).reshape(-1, 2 * steps)


@cache
def _zstd_writer(level: int) -> zstandard.ZstdCompressor:
    return zstandard.ZstdCompressor(level=level)  # writes the content size in the frame


def compress(message: bytes, fmt: WireFormat = WireFormat()) -> bytes:
    """The compressed frame of a serialized ``WorldModel`` message."""
    if fmt.compression == "zstd":
        return _zstd_writer(fmt.level).compress(message)
    return zlib.compress(message, fmt.level)


def serialize(
    world: WorldModel,
    sequence: int,
    scores: np.ndarray | None = None,
    fmt: WireFormat = WireFormat(),
) -> bytes:
    """The bytes of one world model; ``scores``: each object's existence probability
    (default: the tracks' own ``scores`` where they have them, else 1)."""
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
    if scores is not None:
        existence = np.asarray(scores, np.float32)
    elif m and len(tracks.scores) == m:
        existence = tracks.scores  # the tracker's own confidence
    else:
        existence = np.ones(m, np.float32)
    head = world_model_pb2.WorldModel(
        version=WIRE_VERSION,
        sequence=sequence,
        t_represent=world.t_represent,
        t_publish=world.t_publish,
        time_step=forecast.dt,
        waypoints=forecast.trajectories.shape[2],
        resolution_cm=fmt.resolution_cm,
    )
    head.decision.k_cav = world.k_cav
    head.decision.selected_ids.extend(world.selected_ids.tolist())
    head.decision.next_selected_ids.extend(world.next_selected_ids.tolist())
    traj, probs = forecast.trajectories, forecast.probabilities
    keep = (probs > 0) & np.isfinite(traj).all(axis=(2, 3))  # padding of single-mode rows
    keep &= (forecast.source != _STATIONARY)[:, None]
    rows, modes = np.nonzero(keep)  # object of each path, object then mode order
    steps = traj.shape[2]
    flat = traj.reshape(-1, 2 * steps).take(rows * traj.shape[1] + modes, axis=0)
    rel = flat - _box_centres(tracks.boxes, rows, steps)
    rel *= 100.0 / fmt.resolution_cm  # float32: 4 µm at 60 m
    np.rint(rel, out=rel)
    if rel.size and np.abs(rel).max() >= 2**28:  # second differences stay sint32
        raise WireError("a waypoint lies too far for the sint32 encoding")
    second = _second_differences(rel.astype(np.int32))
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
            packed(11, np.bincount(rows, minlength=m), "uint"),
        )
    )
    paths = packed(1, probs[rows, modes], "float") + packed(2, second.ravel(), "sint")
    message = (
        head.SerializeToString()
        + length_delimited(_OBJECTS_FIELD, objects)
        + length_delimited(_PATHS_FIELD, paths)
    )
    return compress(message, fmt)


def _zstd_inflate(data: bytes, limit: int) -> bytes:
    try:
        size = zstandard.get_frame_parameters(data).content_size
    except zstandard.ZstdError as exc:
        raise WireError(f"not a zstd frame ({exc})") from None
    if size > limit:  # also "unknown" (2**64 - 1): the edge always writes the size
        raise WireError(f"message inflates past the {limit}-byte limit")
    try:  # zstd checks the declared size against what it decodes
        return _zstd_reader(limit).decompress(data, allow_extra_data=False)
    except zstandard.ZstdError as exc:
        what = "trailing data" if "unused data" in str(exc) else "truncated or corrupt"
        raise WireError(f"not a valid zstd frame ({what}: {exc})") from None


@cache
def _zstd_reader(limit: int) -> zstandard.ZstdDecompressor:
    return zstandard.ZstdDecompressor(max_window_size=max(limit, 1 << 10))


def _zlib_inflate(data: bytes, limit: int) -> bytes:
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


def inflate(data: bytes, limit: int = WireLimits.max_bytes) -> bytes:
    """The serialized ``WorldModel`` inside a frame, bounded by ``limit`` bytes both ways."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(f"a world model is bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) > limit:
        raise WireError(f"message of {len(data)} bytes exceeds the {limit}-byte limit")
    if data[:4] == ZSTD_MAGIC:
        return _zstd_inflate(data, limit)
    if data[:1] == b"\x78":
        return _zlib_inflate(data, limit)
    raise WireError("neither a zstd frame nor a zlib stream")


def _column(values, dtype, length: int, name: str) -> np.ndarray:
    if len(values) != length:
        raise WireError(f"{name} has {len(values)} entries, expected {length}")
    return np.array(values, dtype)


def _within(a: np.ndarray, lo: float, hi: float) -> bool:
    """Every value in [lo, hi] (False for NaN)."""
    return not a.size or bool(a.min() >= lo and a.max() <= hi)


def _distinct(a: np.ndarray) -> bool:
    """No value repeats. (Sorting: np.unique's first call imports numpy.ma, ~10 ms.)"""
    s = np.sort(a)
    return not bool((s[1:] == s[:-1]).any())


def _require(ok: bool, what: str) -> None:
    if not ok:
        raise WireError(what)


def _parse(message: Message, data: bytes) -> None:
    try:
        message.ParseFromString(data)
    except Exception as exc:  # DecodeError, and anything else the parser raises
        raise WireError(f"not a world model ({type(exc).__name__}: {exc})") from None


def _sections(raw: bytes, limits: WireLimits) -> tuple[Message, bytes]:
    """The header and objects parsed, and the paths' fields still as bytes. Parsing
    costs per value, and 1 MiB of one-byte varints is a million values: so the
    objects may take only what ``max_objects`` objects can, and the paths (parsed
    later, by :func:`_paths`) only what the objects declare."""
    try:
        spans = field_spans(raw, _MAX_FIELDS)
    except ValueError as exc:
        raise WireError(f"not a world model ({exc})") from None
    head = b"".join(raw[a:b] for number, a, b in spans if number != _PATHS_FIELD)
    for field, per_entry, limit in (
        (_OBJECTS_FIELD, _OBJECT_BYTES, limits.max_objects),
        (_DECISION_FIELD, 10, limits.max_selected),
    ):
        size = sum(b - a for number, a, b in spans if number == field)
        most = limit * per_entry + 1024
        _require(size <= most, f"field {field} takes {size} bytes, more than {most}")
    msg = world_model_pb2.WorldModel()
    _parse(msg, head)
    return msg, b"".join(raw[a:b] for number, a, b in spans if number == _PATHS_FIELD)


@dataclass(frozen=True)
class Header:
    """A world model's header and decision without its objects (what a contributor
    needs for the selective uplink)."""

    sequence: int
    t_represent: float
    k_cav: int
    selected_ids: np.ndarray
    next_selected_ids: np.ndarray


def read_header(data: bytes, limits: WireLimits = WireLimits()) -> Header:
    """The header fields of a world model, skipping objects and paths (a fraction of a
    full :func:`deserialize`); WireError on anything that is not a world model."""
    raw = inflate(data, limits.max_bytes)
    try:
        spans = field_spans(raw, _MAX_FIELDS)
    except ValueError as exc:
        raise WireError(f"not a world model ({exc})") from None
    head = b"".join(raw[a:b] for n, a, b in spans if n not in (_OBJECTS_FIELD, _PATHS_FIELD))
    size = sum(b - a for n, a, b in spans if n == _DECISION_FIELD)
    _require(size <= 20 * limits.max_selected + 1024, "decision too large")
    msg = world_model_pb2.WorldModel()
    _parse(msg, head)
    _require(msg.version == WIRE_VERSION, f"unsupported world-model version {msg.version}")
    _require(bool(np.isfinite(msg.t_represent)), "non-finite t_represent")
    asked = np.array(msg.decision.next_selected_ids, np.int64)
    _require(len(asked) < limits.max_selected, f"{len(asked)} next-selected ids")
    selected = np.array(msg.decision.selected_ids, np.int64)
    return Header(
        int(msg.sequence), float(msg.t_represent), int(msg.decision.k_cav), selected, asked
    )


def _paths(fields: bytes, n_paths: int, steps: int) -> Message:
    most = n_paths * (5 + 2 * steps * _SINT32_BYTES) + 1024
    _require(len(fields) <= most, f"paths take {len(fields)} bytes for {n_paths} paths")
    msg = world_model_pb2.WorldModel()
    _parse(msg, fields)
    return msg.paths


def deserialize(data: bytes, limits: WireLimits = WireLimits()) -> Published:
    """Inverse of :func:`serialize`; raises :class:`WireError` on anything else."""
    msg, path_fields = _sections(inflate(data, limits.max_bytes), limits)
    _require(msg.version == WIRE_VERSION, f"unsupported world-model version {msg.version}")
    o = msg.objects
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
    _require(_distinct(ids) and _within(ids, 0, 2**63 - 1), "object ids not unique, >= 0")
    _require(_within(labels, *_CLASSES), "unknown object class")
    _require(_within(source, *_SOURCES), "unknown prediction source")
    _require(bool((ages >= 0).all() and (hits >= 0).all()), "negative age or hits")
    _require(bool(np.isfinite(boxes).all()), "non-finite box")  # (velocity, variance:
    _require(bool(np.isfinite(last_observed).all()), "non-finite last_observed")  # contract)
    _require(_within(existence, 0.0, 1.0), "existence outside [0, 1]")
    _require(bool((variance >= 0).all()), "negative variance")
    still = source == _STATIONARY
    _require(bool((counts <= limits.max_modes).all()), f"more than {limits.max_modes} paths")
    _require(bool((counts[still] == 0).all()), "a stationary object carries paths")
    n_paths = int(counts.sum())
    p = _paths(path_fields, n_paths, steps)
    confidence = _column(p.confidence, np.float32, n_paths, "confidence")
    _require(_within(confidence, 0.0, 1.0), "confidence outside [0, 1]")
    second = _column(p.xy_cm, np.float64, n_paths * steps * 2, "xy_cm")
    resolution = int(msg.resolution_cm) or 1  # absent in the first v2 messages: 1 cm
    _require(resolution <= MAX_RESOLUTION_CM, f"resolution_cm {resolution}")
    k_cav = int(msg.decision.k_cav)
    selected = np.array(msg.decision.selected_ids, np.int64)
    _require(
        0 <= k_cav < limits.max_selected and len(selected) == k_cav + 1,
        f"k_cav {k_cav} with {len(selected)} selected ids",
    )
    _require(_distinct(selected), "selected ids repeat")
    asked = np.array(msg.decision.next_selected_ids, np.int64)
    _require(len(asked) < limits.max_selected, f"{len(asked)} next-selected ids")
    _require(_distinct(asked) and _within(asked, 0, 2**32 - 1), "next-selected ids invalid")
    # Paths back in metres: two running sums over each path's (x + iy) waypoints
    # (exact: every partial sum is an integer below 2**53).
    start = np.cumsum(counts) - counts
    rows = np.repeat(np.arange(m), counts)
    units = second.view(np.complex128).reshape(n_paths, steps)
    np.cumsum(units, axis=1, out=units)
    np.cumsum(units, axis=1, out=units)
    pool = np.empty((n_paths + m, steps, 2), np.float32)  # every path, then each box
    pool[:n_paths] = units.view(np.float64).reshape(n_paths, steps, 2)
    pool[:n_paths] *= resolution / 100.0
    pool[:n_paths] += _box_centres(boxes, rows, steps).reshape(-1, steps, 2)
    pool[n_paths:] = boxes[:, None, :2]
    # (M, modes, T, 2): an object's unused modes repeat its mode 0 (its box if none).
    j = np.arange(limits.max_modes)
    first = np.where(counts > 0, start, n_paths + np.arange(m))
    traj = pool[np.where(j < counts[:, None], start[:, None] + j, first[:, None])]
    probs = np.zeros((m, limits.max_modes), np.float32)
    probs[counts == 0, 0] = 1.0
    probs[rows, np.arange(n_paths) - start[rows]] = confidence
    sums = np.bincount(rows, weights=confidence, minlength=m)
    _require(bool((sums <= 1.0 + 1e-3).all()), "an object's path confidences exceed 1")
    try:
        tracks = Tracks(
            ids, boxes, velocity, variance, ages.astype(np.int32), hits.astype(np.int32),
            last_observed, labels.astype(np.int8), existence.astype(np.float32),
        )  # fmt: skip
        forecast = Forecast(ids.copy(), traj, probs, source.astype(np.int8), t_rep, dt)
        world = WorldModel(t_rep, t_pub, tracks, forecast, k_cav, selected, asked)
    except ConductorError as exc:
        raise WireError(f"invalid world model: {exc}") from None
    return Published(world, int(msg.sequence), existence)
