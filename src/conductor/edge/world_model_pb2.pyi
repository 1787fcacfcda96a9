from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class PredictedPath(_message.Message):
    __slots__ = ("confidence",)
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    confidence: float
    def __init__(self, confidence: _Optional[float] = ...) -> None: ...

class PredictedObject(_message.Message):
    __slots__ = ("object_id", "classification", "existence_probability", "box", "velocity", "position_variance", "age", "hits", "last_observed", "prediction_source", "predicted_paths")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    CLASSIFICATION_FIELD_NUMBER: _ClassVar[int]
    EXISTENCE_PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    BOX_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_FIELD_NUMBER: _ClassVar[int]
    POSITION_VARIANCE_FIELD_NUMBER: _ClassVar[int]
    AGE_FIELD_NUMBER: _ClassVar[int]
    HITS_FIELD_NUMBER: _ClassVar[int]
    LAST_OBSERVED_FIELD_NUMBER: _ClassVar[int]
    PREDICTION_SOURCE_FIELD_NUMBER: _ClassVar[int]
    PREDICTED_PATHS_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    classification: int
    existence_probability: float
    box: _containers.RepeatedScalarFieldContainer[float]
    velocity: _containers.RepeatedScalarFieldContainer[float]
    position_variance: float
    age: int
    hits: int
    last_observed: float
    prediction_source: int
    predicted_paths: _containers.RepeatedCompositeFieldContainer[PredictedPath]
    def __init__(self, object_id: _Optional[int] = ..., classification: _Optional[int] = ..., existence_probability: _Optional[float] = ..., box: _Optional[_Iterable[float]] = ..., velocity: _Optional[_Iterable[float]] = ..., position_variance: _Optional[float] = ..., age: _Optional[int] = ..., hits: _Optional[int] = ..., last_observed: _Optional[float] = ..., prediction_source: _Optional[int] = ..., predicted_paths: _Optional[_Iterable[_Union[PredictedPath, _Mapping]]] = ...) -> None: ...

class Decision(_message.Message):
    __slots__ = ("k_cav", "selected_ids")
    K_CAV_FIELD_NUMBER: _ClassVar[int]
    SELECTED_IDS_FIELD_NUMBER: _ClassVar[int]
    k_cav: int
    selected_ids: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, k_cav: _Optional[int] = ..., selected_ids: _Optional[_Iterable[int]] = ...) -> None: ...

class WorldModel(_message.Message):
    __slots__ = ("version", "sequence", "t_represent", "t_publish", "time_step", "waypoints", "objects", "decision", "paths_cm")
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    T_REPRESENT_FIELD_NUMBER: _ClassVar[int]
    T_PUBLISH_FIELD_NUMBER: _ClassVar[int]
    TIME_STEP_FIELD_NUMBER: _ClassVar[int]
    WAYPOINTS_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    DECISION_FIELD_NUMBER: _ClassVar[int]
    PATHS_CM_FIELD_NUMBER: _ClassVar[int]
    version: int
    sequence: int
    t_represent: float
    t_publish: float
    time_step: float
    waypoints: int
    objects: _containers.RepeatedCompositeFieldContainer[PredictedObject]
    decision: Decision
    paths_cm: bytes
    def __init__(self, version: _Optional[int] = ..., sequence: _Optional[int] = ..., t_represent: _Optional[float] = ..., t_publish: _Optional[float] = ..., time_step: _Optional[float] = ..., waypoints: _Optional[int] = ..., objects: _Optional[_Iterable[_Union[PredictedObject, _Mapping]]] = ..., decision: _Optional[_Union[Decision, _Mapping]] = ..., paths_cm: _Optional[bytes] = ...) -> None: ...
