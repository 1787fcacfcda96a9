from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Decision(_message.Message):
    __slots__ = ("k_cav", "selected_ids", "next_selected_ids")
    K_CAV_FIELD_NUMBER: _ClassVar[int]
    SELECTED_IDS_FIELD_NUMBER: _ClassVar[int]
    NEXT_SELECTED_IDS_FIELD_NUMBER: _ClassVar[int]
    k_cav: int
    selected_ids: _containers.RepeatedScalarFieldContainer[int]
    next_selected_ids: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, k_cav: _Optional[int] = ..., selected_ids: _Optional[_Iterable[int]] = ..., next_selected_ids: _Optional[_Iterable[int]] = ...) -> None: ...

class Objects(_message.Message):
    __slots__ = ("id", "classification", "existence_probability", "box", "velocity", "position_variance", "age", "hits", "last_observed", "prediction_source", "path_count")
    ID_FIELD_NUMBER: _ClassVar[int]
    CLASSIFICATION_FIELD_NUMBER: _ClassVar[int]
    EXISTENCE_PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    BOX_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_FIELD_NUMBER: _ClassVar[int]
    POSITION_VARIANCE_FIELD_NUMBER: _ClassVar[int]
    AGE_FIELD_NUMBER: _ClassVar[int]
    HITS_FIELD_NUMBER: _ClassVar[int]
    LAST_OBSERVED_FIELD_NUMBER: _ClassVar[int]
    PREDICTION_SOURCE_FIELD_NUMBER: _ClassVar[int]
    PATH_COUNT_FIELD_NUMBER: _ClassVar[int]
    id: _containers.RepeatedScalarFieldContainer[int]
    classification: _containers.RepeatedScalarFieldContainer[int]
    existence_probability: _containers.RepeatedScalarFieldContainer[float]
    box: _containers.RepeatedScalarFieldContainer[float]
    velocity: _containers.RepeatedScalarFieldContainer[float]
    position_variance: _containers.RepeatedScalarFieldContainer[float]
    age: _containers.RepeatedScalarFieldContainer[int]
    hits: _containers.RepeatedScalarFieldContainer[int]
    last_observed: _containers.RepeatedScalarFieldContainer[float]
    prediction_source: _containers.RepeatedScalarFieldContainer[int]
    path_count: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, id: _Optional[_Iterable[int]] = ..., classification: _Optional[_Iterable[int]] = ..., existence_probability: _Optional[_Iterable[float]] = ..., box: _Optional[_Iterable[float]] = ..., velocity: _Optional[_Iterable[float]] = ..., position_variance: _Optional[_Iterable[float]] = ..., age: _Optional[_Iterable[int]] = ..., hits: _Optional[_Iterable[int]] = ..., last_observed: _Optional[_Iterable[float]] = ..., prediction_source: _Optional[_Iterable[int]] = ..., path_count: _Optional[_Iterable[int]] = ...) -> None: ...

class Paths(_message.Message):
    __slots__ = ("confidence", "xy_cm")
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    XY_CM_FIELD_NUMBER: _ClassVar[int]
    confidence: _containers.RepeatedScalarFieldContainer[float]
    xy_cm: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, confidence: _Optional[_Iterable[float]] = ..., xy_cm: _Optional[_Iterable[int]] = ...) -> None: ...

class WorldModel(_message.Message):
    __slots__ = ("version", "sequence", "t_represent", "t_publish", "time_step", "waypoints", "decision", "objects", "paths", "resolution_cm")
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    T_REPRESENT_FIELD_NUMBER: _ClassVar[int]
    T_PUBLISH_FIELD_NUMBER: _ClassVar[int]
    TIME_STEP_FIELD_NUMBER: _ClassVar[int]
    WAYPOINTS_FIELD_NUMBER: _ClassVar[int]
    DECISION_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    PATHS_FIELD_NUMBER: _ClassVar[int]
    RESOLUTION_CM_FIELD_NUMBER: _ClassVar[int]
    version: int
    sequence: int
    t_represent: float
    t_publish: float
    time_step: float
    waypoints: int
    decision: Decision
    objects: Objects
    paths: Paths
    resolution_cm: int
    def __init__(self, version: _Optional[int] = ..., sequence: _Optional[int] = ..., t_represent: _Optional[float] = ..., t_publish: _Optional[float] = ..., time_step: _Optional[float] = ..., waypoints: _Optional[int] = ..., decision: _Optional[_Union[Decision, _Mapping]] = ..., objects: _Optional[_Union[Objects, _Mapping]] = ..., paths: _Optional[_Union[Paths, _Mapping]] = ..., resolution_cm: _Optional[int] = ...) -> None: ...
