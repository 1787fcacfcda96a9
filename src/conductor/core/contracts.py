"""Typed contracts between stages (DESIGN.md §3).

Every contract is a frozen dataclass holding numpy arrays whose shapes, dtypes and
units are documented on the class and checked in ``__post_init__``. Conventions:

* locale frame: right-handed, origin at the RSU pole's ground point, x east,
  y north, z up; metres, seconds, radians, yaw counter-clockwise from +x;
* boxes: ``(x, y, z, l, w, h, yaw)`` float32, shape ``(N, 7)``, z at the box centre;
* poses: 4x4 SE(3) float64 matrices agent→locale, where an agent's frame is the
  frame of its LiDAR (origin at the sensor, x forward, z up).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from enum import IntEnum

import numpy as np

from conductor.core.errors import ContractError

BOX_DIM = 7


class ObjectClass(IntEnum):
    """Object categories of the ground truth and of detections."""

    CAR = 0
    VAN = 1
    TRUCK = 2
    PEDESTRIAN = 3
    CYCLIST = 4


class AgentKind(IntEnum):
    """What a cooperating agent is."""

    RSU = 0
    CAV = 1


class PredictionSource(IntEnum):
    """Where a track's published trajectory came from."""

    FRESH = 0
    CACHED = 1
    LINEAR = 2
    STATIONARY = 3


def check_array(
    value: np.ndarray,
    name: str,
    shape: tuple[int | None, ...],
    dtype: type | np.dtype | None = None,
    finite: bool = False,
) -> None:
    """Raise :class:`ContractError` unless ``value`` matches ``shape`` (None = any)."""
    if not isinstance(value, np.ndarray):
        raise ContractError(f"{name}: expected a numpy array, got {type(value).__name__}")
    if value.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(value.shape, shape, strict=True)
    ):
        want_s = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ContractError(f"{name}: expected shape {want_s}, got {value.shape}")
    if dtype is not None and value.dtype != np.dtype(dtype):
        raise ContractError(f"{name}: expected dtype {np.dtype(dtype)}, got {value.dtype}")
    if finite and value.size and not np.all(np.isfinite(value)):
        raise ContractError(f"{name}: contains NaN or infinite values")


def _same_length(name: str, *arrays: np.ndarray) -> None:
    lengths = {a.shape[0] for a in arrays}
    if len(lengths) > 1:
        raise ContractError(f"{name}: arrays disagree in length {sorted(lengths)}")


MAX_AGENT_ID = 2**63 - 1


def check_agent_id(value: object, name: str) -> int:
    """An agent id: an int (not a bool) in [0, 2**63 - 1]; returned as a Python int."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ContractError(f"{name}: expected an integer id, got {type(value).__name__}")
    if not 0 <= int(value) <= MAX_AGENT_ID:
        raise ContractError(f"{name}: id {value} outside [0, 2**63 - 1]")
    return int(value)


def check_kind(value: object, name: str) -> AgentKind:
    """A known :class:`AgentKind` (an int of one is accepted and converted)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ContractError(f"{name}: kind must be an AgentKind, got {type(value).__name__}")
    try:
        return AgentKind(int(value))
    except ValueError:
        raise ContractError(f"{name}: unknown agent kind {value}") from None


def freeze_fields(contract: object) -> None:
    """Hold every array field of a (frozen) contract as a read-only view: no consumer
    can change, through the contract, what another stage was handed. (The producer's
    own array stays writable; the contracts that cross a trust boundary, the
    uplink's, keep a read-only copy instead: :func:`frozen_copy`.)"""
    for f in fields(contract):  # type: ignore[arg-type]
        value = getattr(contract, f.name)
        if isinstance(value, np.ndarray) and value.flags.writeable:
            view = value.view()
            view.flags.writeable = False
            object.__setattr__(contract, f.name, view)


def frozen_copy(value: np.ndarray) -> np.ndarray:
    """A read-only copy, so nothing can change an array after a contract checked it."""
    out = np.array(value, copy=True)
    out.flags.writeable = False
    return out


def check_pose(pose: np.ndarray, name: str = "pose") -> None:
    """A 4x4 finite rigid transform with an orthonormal rotation and last row 0 0 0 1."""
    check_array(pose, name, (4, 4), np.float64, finite=True)
    # In plain floats: numpy's allclose and det cost ~0.3 ms per pose, and the edge's
    # gate checks one per uplinked frame. The tolerances are allclose's: |a − b| ≤
    # atol + 1e-5·|b|, with atol 1e-5 for R Rᵀ = I and 1e-8 for the last row.
    m = pose.tolist()
    r0, r1, r2 = (row[:3] for row in m[:3])
    for i, a in enumerate((r0, r1, r2)):
        for j, b in enumerate((r0, r1, r2)):
            want = 1.0 if i == j else 0.0
            if abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] - want) > 1e-5 + 1e-5 * want:
                raise ContractError(f"{name}: rotation part is not a proper rotation")
    det = (
        r0[0] * (r1[1] * r2[2] - r1[2] * r2[1])
        - r0[1] * (r1[0] * r2[2] - r1[2] * r2[0])
        + r0[2] * (r1[0] * r2[1] - r1[1] * r2[0])
    )
    if det < 0:
        raise ContractError(f"{name}: rotation part is not a proper rotation")
    last = m[3]
    if any(abs(v - w) > 1e-8 + 1e-5 * w for v, w in zip(last, (0.0, 0.0, 0.0, 1.0), strict=True)):
        raise ContractError(f"{name}: last row must be 0 0 0 1")


@dataclass(frozen=True)
class PointCloud:
    """One LiDAR sweep in the sensor frame.

    xyz: (N, 3) float32, metres, sensor frame.
    intensity: (N,) float32 in [0, 1].
    hit_id: (N,) int32, id of what each return hit (see ``conductor.sim.ids``);
        -1 where unknown (real datasets).
    t_sense: time of the sweep, seconds.
    ray_index: (N,) int32, index of the return's ray in the sensor's row-major
        (channel, azimuth) grid; -1 where unknown. Empty means unknown for all.
    """

    xyz: np.ndarray
    intensity: np.ndarray
    hit_id: np.ndarray
    t_sense: float
    ray_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))

    def __post_init__(self) -> None:
        check_array(self.xyz, "PointCloud.xyz", (None, 3), np.float32, finite=True)
        check_array(self.intensity, "PointCloud.intensity", (None,), np.float32, finite=True)
        check_array(self.hit_id, "PointCloud.hit_id", (None,), np.int32)
        if self.ray_index.shape[0] == 0 and self.xyz.shape[0] > 0:
            object.__setattr__(self, "ray_index", np.full(self.xyz.shape[0], -1, np.int32))
        check_array(self.ray_index, "PointCloud.ray_index", (None,), np.int32)
        _same_length("PointCloud", self.xyz, self.intensity, self.hit_id, self.ray_index)
        freeze_fields(self)

    def __len__(self) -> int:
        return int(self.xyz.shape[0])


@dataclass(frozen=True)
class AgentPose:
    """Where a cooperating agent's LiDAR is.

    agent_id: the RSU has id 0; a CAV's agent id equals its object id.
    pose: (4, 4) float64 SE(3), agent (LiDAR) frame → locale frame.
    """

    agent_id: int
    kind: AgentKind
    pose: np.ndarray

    def __post_init__(self) -> None:
        agent_id = check_agent_id(self.agent_id, "AgentPose.agent_id")
        object.__setattr__(self, "agent_id", agent_id)
        object.__setattr__(self, "kind", check_kind(self.kind, f"AgentPose[{agent_id}]"))
        check_pose(self.pose, f"AgentPose[{agent_id}].pose")
        object.__setattr__(self, "pose", frozen_copy(self.pose))


@dataclass(frozen=True)
class AgentScan:
    """One agent's pose and the sweep it took at that pose.

    localized: (4, 4) float64, the agent's own estimate of ``agent.pose`` (GNSS/INS
    with its error): what it reports in its messages. None: exact.
    """

    agent: AgentPose
    cloud: PointCloud
    localized: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.localized is not None:
            check_pose(self.localized, f"AgentScan[{self.agent.agent_id}].localized")
            object.__setattr__(self, "localized", frozen_copy(self.localized))

    @property
    def reported_pose(self) -> np.ndarray:
        """The pose the agent believes it has and reports."""
        return self.agent.pose if self.localized is None else self.localized


@dataclass(frozen=True)
class GroundTruth:
    """Exact ground truth of one frame, locale frame.

    ids: (M,) int64 object ids (stable over a run).
    classes: (M,) int8 :class:`ObjectClass` values.
    boxes: (M, 7) float32 boxes.
    velocities: (M, 3) float32, m/s.
    parked: (M,) bool, object never moves (parked vehicles).
    in_locale: (M,) bool, object lies within the locale radius of the RSU.
    rsu_occluded: (M,) bool, 3D line of sight from the RSU blocked by other objects.
    rsu_points: (M,) int32, RSU LiDAR returns on the object.
    rsu_occluded_points: (M,) bool, inside the RSU's range and FOV with fewer than
        k RSU returns (the point-count definition).
    visible_points: (M, A) int32, returns on each object per agent, columns in the
        order of ``Frame.agents``.
    """

    ids: np.ndarray
    classes: np.ndarray
    boxes: np.ndarray
    velocities: np.ndarray
    parked: np.ndarray
    in_locale: np.ndarray
    rsu_occluded: np.ndarray
    rsu_points: np.ndarray
    rsu_occluded_points: np.ndarray
    visible_points: np.ndarray

    def __post_init__(self) -> None:
        check_array(self.ids, "GroundTruth.ids", (None,), np.int64)
        check_array(self.classes, "GroundTruth.classes", (None,), np.int8)
        check_array(self.boxes, "GroundTruth.boxes", (None, BOX_DIM), np.float32, finite=True)
        check_array(self.velocities, "GroundTruth.velocities", (None, 3), np.float32, True)
        for name in ("parked", "in_locale", "rsu_occluded", "rsu_occluded_points"):
            check_array(getattr(self, name), f"GroundTruth.{name}", (None,), np.bool_)
        check_array(self.rsu_points, "GroundTruth.rsu_points", (None,), np.int32)
        check_array(self.visible_points, "GroundTruth.visible_points", (None, None), np.int32)
        _same_length(
            "GroundTruth",
            self.ids,
            self.classes,
            self.boxes,
            self.velocities,
            self.parked,
            self.in_locale,
            self.rsu_occluded,
            self.rsu_points,
            self.rsu_occluded_points,
            self.visible_points,
        )
        freeze_fields(self)

    def __len__(self) -> int:
        return int(self.ids.shape[0])


@dataclass(frozen=True)
class Frame:
    """One 10 Hz frame of a locale: every cooperating agent's sweep and the truth.

    index: frame number within the run. t: scene time, seconds.
    agents: the RSU first, then the cooperating CAVs.
    signal_phase: index of the active signal phase (see the recording's map).
    """

    index: int
    t: float
    agents: tuple[AgentScan, ...]
    gt: GroundTruth
    signal_phase: int = 0

    def __post_init__(self) -> None:
        if self.gt.visible_points.shape[1] != len(self.agents):
            raise ContractError(
                f"Frame {self.index}: visible_points has {self.gt.visible_points.shape[1]} "
                f"columns for {len(self.agents)} agents"
            )

    @property
    def n_cooperating(self) -> int:
        """N of the paper: the RSU plus the cooperating CAVs."""
        return len(self.agents)


@dataclass(frozen=True)
class FeatureMessage:
    """What one contributor uplinks per cycle: its encoded BEV features and PSM.

    payload: encoded bytes (see ``conductor.perception.codec``).
    pose: (4, 4) float64 agent→locale at ``t_sense``.
    """

    agent_id: int
    kind: AgentKind
    t_sense: float
    pose: np.ndarray
    payload: bytes

    def __post_init__(self) -> None:
        agent_id = check_agent_id(self.agent_id, "FeatureMessage.agent_id")
        object.__setattr__(self, "agent_id", agent_id)
        object.__setattr__(self, "kind", check_kind(self.kind, f"FeatureMessage[{agent_id}]"))
        t = self.t_sense
        if isinstance(t, bool) or not isinstance(t, int | float | np.floating | np.integer):
            raise ContractError(f"FeatureMessage[{agent_id}]: t_sense must be a number")
        if not np.isfinite(t):
            raise ContractError(f"FeatureMessage[{agent_id}]: t_sense is not finite")
        object.__setattr__(self, "t_sense", float(t))
        check_pose(self.pose, f"FeatureMessage[{agent_id}].pose")
        object.__setattr__(self, "pose", frozen_copy(self.pose))
        if not isinstance(self.payload, bytes | bytearray | memoryview):
            raise ContractError(f"FeatureMessage[{agent_id}]: payload must be bytes")
        if not isinstance(self.payload, bytes):
            object.__setattr__(self, "payload", bytes(self.payload))


@dataclass(frozen=True)
class Detections:
    """Detected boxes in the locale frame.

    boxes: (N, 7) float32. scores: (N,) float32 in [0, 1]. labels: (N,) int8
    :class:`ObjectClass`. t_sense: the scene time the detections reflect.
    """

    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    t_sense: float

    def __post_init__(self) -> None:
        check_array(self.boxes, "Detections.boxes", (None, BOX_DIM), np.float32, finite=True)
        check_array(self.scores, "Detections.scores", (None,), np.float32, finite=True)
        check_array(self.labels, "Detections.labels", (None,), np.int8)
        _same_length("Detections", self.boxes, self.scores, self.labels)
        freeze_fields(self)

    def __len__(self) -> int:
        return int(self.boxes.shape[0])


@dataclass(frozen=True)
class Tracks:
    """Confirmed tracks after an update, locale frame.

    ids: (M,) int64 stable track ids. boxes: (M, 7) float32.
    velocities: (M, 3) float32 m/s. position_var: (M,) float32, trace of the xy
    position covariance, m². ages: (M,) int32 updates since birth. hits: (M,) int32.
    last_observed: (M,) float64, scene time of the last associated detection.
    scores: (M,) float32 in [0, 1], the track's confidence (its detections' scores,
    smoothed by the tracker), or empty where the producer has none (ground truth, an
    older producer): unknown, not zero.
    """

    ids: np.ndarray
    boxes: np.ndarray
    velocities: np.ndarray
    position_var: np.ndarray
    ages: np.ndarray
    hits: np.ndarray
    last_observed: np.ndarray
    labels: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))

    def __post_init__(self) -> None:
        check_array(self.ids, "Tracks.ids", (None,), np.int64)
        check_array(self.boxes, "Tracks.boxes", (None, BOX_DIM), np.float32, finite=True)
        check_array(self.velocities, "Tracks.velocities", (None, 3), np.float32, finite=True)
        check_array(self.position_var, "Tracks.position_var", (None,), np.float32, True)
        check_array(self.ages, "Tracks.ages", (None,), np.int32)
        check_array(self.hits, "Tracks.hits", (None,), np.int32)
        check_array(self.last_observed, "Tracks.last_observed", (None,), np.float64)
        if self.labels.shape[0] == 0 and self.ids.shape[0] > 0:
            object.__setattr__(self, "labels", np.zeros(self.ids.shape[0], np.int8))
        check_array(self.labels, "Tracks.labels", (None,), np.int8)
        check_array(self.scores, "Tracks.scores", (None,), np.float32, finite=True)
        if len(self.scores) and len(self.scores) != len(self.ids):
            raise ContractError(
                f"Tracks.scores: {len(self.scores)} scores for {len(self.ids)} tracks"
            )
        if len(self.scores) and ((self.scores < 0).any() or (self.scores > 1).any()):
            raise ContractError("Tracks.scores must lie in [0, 1]")
        _same_length(
            "Tracks",
            self.ids,
            self.boxes,
            self.velocities,
            self.position_var,
            self.ages,
            self.hits,
            self.last_observed,
            self.labels,
        )
        freeze_fields(self)

    def __len__(self) -> int:
        return int(self.ids.shape[0])


@dataclass(frozen=True)
class Forecast:
    """Predicted trajectories for tracks, locale frame.

    track_ids: (M,) int64. trajectories: (M, K, T, 2) float32 xy waypoints at
    ``dt`` spacing starting one step after ``t_origin``. probabilities: (M, K)
    float32, each row sums to 1 over its valid modes. source: (M,) int8
    :class:`PredictionSource`.
    """

    track_ids: np.ndarray
    trajectories: np.ndarray
    probabilities: np.ndarray
    source: np.ndarray
    t_origin: float
    dt: float = 0.1

    def __post_init__(self) -> None:
        check_array(self.track_ids, "Forecast.track_ids", (None,), np.int64)
        check_array(
            self.trajectories, "Forecast.trajectories", (None, None, None, 2), np.float32, True
        )
        check_array(self.probabilities, "Forecast.probabilities", (None, None), np.float32, True)
        check_array(self.source, "Forecast.source", (None,), np.int8)
        _same_length("Forecast", self.track_ids, self.trajectories, self.probabilities, self.source)
        if self.trajectories.shape[1] != self.probabilities.shape[1]:
            raise ContractError("Forecast: trajectories and probabilities disagree on modes")
        if self.dt <= 0:
            raise ContractError(f"Forecast.dt must be positive, got {self.dt}")
        freeze_fields(self)


@dataclass(frozen=True)
class StageTimings:
    """Edge compute per stage of one update, milliseconds."""

    filter: float = 0.0
    decode: float = 0.0
    fuse: float = 0.0
    detect: float = 0.0
    track: float = 0.0
    predict: float = 0.0
    serialize: float = 0.0
    overhead: float = 0.0

    @property
    def total(self) -> float:
        return (
            self.filter
            + self.decode
            + self.fuse
            + self.detect
            + self.track
            + self.predict
            + self.serialize
            + self.overhead
        )


@dataclass(frozen=True)
class WorldModel:
    """One published world-model update.

    t_represent: the scene time it reflects (oldest ``t_sense`` among fused inputs).
    t_publish: when the edge published it. AoI = t_consume − t_represent.
    k_cav: CAV contributors fused. selected_ids: (K,) int64 agent ids fused (RSU first).
    next_selected_ids: the CAVs the edge asks for their full feature message next cycle
    (the selective uplink: the others send only PSM + pose); empty when not used.
    """

    t_represent: float
    t_publish: float
    tracks: Tracks
    forecast: Forecast
    k_cav: int
    selected_ids: np.ndarray
    next_selected_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def __post_init__(self) -> None:
        check_array(self.selected_ids, "WorldModel.selected_ids", (None,), np.int64)
        check_array(self.next_selected_ids, "WorldModel.next_selected_ids", (None,), np.int64)
        if self.t_publish < self.t_represent:
            raise ContractError("WorldModel: t_publish precedes t_represent")
        freeze_fields(self)
