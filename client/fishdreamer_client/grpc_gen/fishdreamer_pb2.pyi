from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class FovCircle(_message.Message):
    __slots__ = ("cx", "cy", "r")
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    R_FIELD_NUMBER: _ClassVar[int]
    cx: float
    cy: float
    r: float
    def __init__(self, cx: _Optional[float] = ..., cy: _Optional[float] = ..., r: _Optional[float] = ...) -> None: ...

class CompleteRequest(_message.Message):
    __slots__ = ("image", "fov_circle", "gt_image", "gt_label", "include_confidence", "omit_label", "request_id", "image_format", "image_quality", "label_format", "omit_completed", "camera_id", "reset_camera", "require_fov", "include_source")
    IMAGE_FIELD_NUMBER: _ClassVar[int]
    FOV_CIRCLE_FIELD_NUMBER: _ClassVar[int]
    GT_IMAGE_FIELD_NUMBER: _ClassVar[int]
    GT_LABEL_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    OMIT_LABEL_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    IMAGE_FORMAT_FIELD_NUMBER: _ClassVar[int]
    IMAGE_QUALITY_FIELD_NUMBER: _ClassVar[int]
    LABEL_FORMAT_FIELD_NUMBER: _ClassVar[int]
    OMIT_COMPLETED_FIELD_NUMBER: _ClassVar[int]
    CAMERA_ID_FIELD_NUMBER: _ClassVar[int]
    RESET_CAMERA_FIELD_NUMBER: _ClassVar[int]
    REQUIRE_FOV_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_SOURCE_FIELD_NUMBER: _ClassVar[int]
    image: bytes
    fov_circle: FovCircle
    gt_image: bytes
    gt_label: bytes
    include_confidence: bool
    omit_label: bool
    request_id: str
    image_format: str
    image_quality: int
    label_format: str
    omit_completed: bool
    camera_id: str
    reset_camera: bool
    require_fov: bool
    include_source: bool
    def __init__(self, image: _Optional[bytes] = ..., fov_circle: _Optional[_Union[FovCircle, _Mapping]] = ..., gt_image: _Optional[bytes] = ..., gt_label: _Optional[bytes] = ..., include_confidence: _Optional[bool] = ..., omit_label: _Optional[bool] = ..., request_id: _Optional[str] = ..., image_format: _Optional[str] = ..., image_quality: _Optional[int] = ..., label_format: _Optional[str] = ..., omit_completed: _Optional[bool] = ..., camera_id: _Optional[str] = ..., reset_camera: _Optional[bool] = ..., require_fov: _Optional[bool] = ..., include_source: _Optional[bool] = ...) -> None: ...

class Timings(_message.Message):
    __slots__ = ("decode", "prepare", "queue_wait", "inference", "postprocess", "encode", "total")
    DECODE_FIELD_NUMBER: _ClassVar[int]
    PREPARE_FIELD_NUMBER: _ClassVar[int]
    QUEUE_WAIT_FIELD_NUMBER: _ClassVar[int]
    INFERENCE_FIELD_NUMBER: _ClassVar[int]
    POSTPROCESS_FIELD_NUMBER: _ClassVar[int]
    ENCODE_FIELD_NUMBER: _ClassVar[int]
    TOTAL_FIELD_NUMBER: _ClassVar[int]
    decode: float
    prepare: float
    queue_wait: float
    inference: float
    postprocess: float
    encode: float
    total: float
    def __init__(self, decode: _Optional[float] = ..., prepare: _Optional[float] = ..., queue_wait: _Optional[float] = ..., inference: _Optional[float] = ..., postprocess: _Optional[float] = ..., encode: _Optional[float] = ..., total: _Optional[float] = ...) -> None: ...

class RegionValues(_message.Message):
    __slots__ = ("in_fov", "beyond_fov")
    class InFovEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    class BeyondFovEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    IN_FOV_FIELD_NUMBER: _ClassVar[int]
    BEYOND_FOV_FIELD_NUMBER: _ClassVar[int]
    in_fov: _containers.ScalarMap[str, float]
    beyond_fov: _containers.ScalarMap[str, float]
    def __init__(self, in_fov: _Optional[_Mapping[str, float]] = ..., beyond_fov: _Optional[_Mapping[str, float]] = ...) -> None: ...

class CompletionMetrics(_message.Message):
    __slots__ = ("timings_ms", "batch_size", "runtime", "device", "precision", "blind_fraction", "class_fractions", "mean_confidence_in_fov", "mean_confidence_beyond_fov", "quality", "completed_fraction", "uncovered_fraction", "fov_source", "source_fractions")
    class QualityEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    TIMINGS_MS_FIELD_NUMBER: _ClassVar[int]
    BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    RUNTIME_FIELD_NUMBER: _ClassVar[int]
    DEVICE_FIELD_NUMBER: _ClassVar[int]
    PRECISION_FIELD_NUMBER: _ClassVar[int]
    BLIND_FRACTION_FIELD_NUMBER: _ClassVar[int]
    CLASS_FRACTIONS_FIELD_NUMBER: _ClassVar[int]
    MEAN_CONFIDENCE_IN_FOV_FIELD_NUMBER: _ClassVar[int]
    MEAN_CONFIDENCE_BEYOND_FOV_FIELD_NUMBER: _ClassVar[int]
    QUALITY_FIELD_NUMBER: _ClassVar[int]
    COMPLETED_FRACTION_FIELD_NUMBER: _ClassVar[int]
    UNCOVERED_FRACTION_FIELD_NUMBER: _ClassVar[int]
    FOV_SOURCE_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FRACTIONS_FIELD_NUMBER: _ClassVar[int]
    timings_ms: Timings
    batch_size: int
    runtime: str
    device: str
    precision: str
    blind_fraction: float
    class_fractions: RegionValues
    mean_confidence_in_fov: float
    mean_confidence_beyond_fov: float
    quality: _containers.ScalarMap[str, float]
    completed_fraction: float
    uncovered_fraction: float
    fov_source: str
    source_fractions: SourceFractions
    def __init__(self, timings_ms: _Optional[_Union[Timings, _Mapping]] = ..., batch_size: _Optional[int] = ..., runtime: _Optional[str] = ..., device: _Optional[str] = ..., precision: _Optional[str] = ..., blind_fraction: _Optional[float] = ..., class_fractions: _Optional[_Union[RegionValues, _Mapping]] = ..., mean_confidence_in_fov: _Optional[float] = ..., mean_confidence_beyond_fov: _Optional[float] = ..., quality: _Optional[_Mapping[str, float]] = ..., completed_fraction: _Optional[float] = ..., uncovered_fraction: _Optional[float] = ..., fov_source: _Optional[str] = ..., source_fractions: _Optional[_Union[SourceFractions, _Mapping]] = ...) -> None: ...

class SourceFractions(_message.Message):
    __slots__ = ("observed", "model", "fill")
    OBSERVED_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    FILL_FIELD_NUMBER: _ClassVar[int]
    observed: float
    model: float
    fill: float
    def __init__(self, observed: _Optional[float] = ..., model: _Optional[float] = ..., fill: _Optional[float] = ...) -> None: ...

class CompleteResponse(_message.Message):
    __slots__ = ("request_id", "width", "height", "fov_circle", "completed_image_png", "label_png", "label_color_png", "confidence_png", "metrics", "completed_image_format", "completed_image", "source_png")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    FOV_CIRCLE_FIELD_NUMBER: _ClassVar[int]
    COMPLETED_IMAGE_PNG_FIELD_NUMBER: _ClassVar[int]
    LABEL_PNG_FIELD_NUMBER: _ClassVar[int]
    LABEL_COLOR_PNG_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_PNG_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    COMPLETED_IMAGE_FORMAT_FIELD_NUMBER: _ClassVar[int]
    COMPLETED_IMAGE_FIELD_NUMBER: _ClassVar[int]
    SOURCE_PNG_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    width: int
    height: int
    fov_circle: FovCircle
    completed_image_png: bytes
    label_png: bytes
    label_color_png: bytes
    confidence_png: bytes
    metrics: CompletionMetrics
    completed_image_format: str
    completed_image: bytes
    source_png: bytes
    def __init__(self, request_id: _Optional[str] = ..., width: _Optional[int] = ..., height: _Optional[int] = ..., fov_circle: _Optional[_Union[FovCircle, _Mapping]] = ..., completed_image_png: _Optional[bytes] = ..., label_png: _Optional[bytes] = ..., label_color_png: _Optional[bytes] = ..., confidence_png: _Optional[bytes] = ..., metrics: _Optional[_Union[CompletionMetrics, _Mapping]] = ..., completed_image_format: _Optional[str] = ..., completed_image: _Optional[bytes] = ..., source_png: _Optional[bytes] = ...) -> None: ...

class StreamFrame(_message.Message):
    __slots__ = ("frame_id", "request")
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    REQUEST_FIELD_NUMBER: _ClassVar[int]
    frame_id: str
    request: CompleteRequest
    def __init__(self, frame_id: _Optional[str] = ..., request: _Optional[_Union[CompleteRequest, _Mapping]] = ...) -> None: ...

class FrameError(_message.Message):
    __slots__ = ("code", "code_name", "error", "detail", "retry_after_s")
    CODE_FIELD_NUMBER: _ClassVar[int]
    CODE_NAME_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    RETRY_AFTER_S_FIELD_NUMBER: _ClassVar[int]
    code: int
    code_name: str
    error: str
    detail: str
    retry_after_s: float
    def __init__(self, code: _Optional[int] = ..., code_name: _Optional[str] = ..., error: _Optional[str] = ..., detail: _Optional[str] = ..., retry_after_s: _Optional[float] = ...) -> None: ...

class StreamResult(_message.Message):
    __slots__ = ("frame_id", "result", "error")
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    RESULT_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    frame_id: str
    result: CompleteResponse
    error: FrameError
    def __init__(self, frame_id: _Optional[str] = ..., result: _Optional[_Union[CompleteResponse, _Mapping]] = ..., error: _Optional[_Union[FrameError, _Mapping]] = ...) -> None: ...

class GetModelInfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ClassInfo(_message.Message):
    __slots__ = ("train_id", "name", "color")
    TRAIN_ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    COLOR_FIELD_NUMBER: _ClassVar[int]
    train_id: int
    name: str
    color: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, train_id: _Optional[int] = ..., name: _Optional[str] = ..., color: _Optional[_Iterable[int]] = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("variant", "input_size", "num_classes", "classes", "runtime", "device", "precision", "provenance", "max_batch_size", "max_batch_delay_ms", "max_queue", "runtime_detail", "runtime_selection", "batch_wait")
    class ProvenanceEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    VARIANT_FIELD_NUMBER: _ClassVar[int]
    INPUT_SIZE_FIELD_NUMBER: _ClassVar[int]
    NUM_CLASSES_FIELD_NUMBER: _ClassVar[int]
    CLASSES_FIELD_NUMBER: _ClassVar[int]
    RUNTIME_FIELD_NUMBER: _ClassVar[int]
    DEVICE_FIELD_NUMBER: _ClassVar[int]
    PRECISION_FIELD_NUMBER: _ClassVar[int]
    PROVENANCE_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    MAX_BATCH_DELAY_MS_FIELD_NUMBER: _ClassVar[int]
    MAX_QUEUE_FIELD_NUMBER: _ClassVar[int]
    RUNTIME_DETAIL_FIELD_NUMBER: _ClassVar[int]
    RUNTIME_SELECTION_FIELD_NUMBER: _ClassVar[int]
    BATCH_WAIT_FIELD_NUMBER: _ClassVar[int]
    variant: str
    input_size: int
    num_classes: int
    classes: _containers.RepeatedCompositeFieldContainer[ClassInfo]
    runtime: str
    device: str
    precision: str
    provenance: _containers.ScalarMap[str, str]
    max_batch_size: int
    max_batch_delay_ms: float
    max_queue: int
    runtime_detail: str
    runtime_selection: str
    batch_wait: str
    def __init__(self, variant: _Optional[str] = ..., input_size: _Optional[int] = ..., num_classes: _Optional[int] = ..., classes: _Optional[_Iterable[_Union[ClassInfo, _Mapping]]] = ..., runtime: _Optional[str] = ..., device: _Optional[str] = ..., precision: _Optional[str] = ..., provenance: _Optional[_Mapping[str, str]] = ..., max_batch_size: _Optional[int] = ..., max_batch_delay_ms: _Optional[float] = ..., max_queue: _Optional[int] = ..., runtime_detail: _Optional[str] = ..., runtime_selection: _Optional[str] = ..., batch_wait: _Optional[str] = ...) -> None: ...

class GetCameraHealthRequest(_message.Message):
    __slots__ = ("camera_id", "limit", "only")
    CAMERA_ID_FIELD_NUMBER: _ClassVar[int]
    LIMIT_FIELD_NUMBER: _ClassVar[int]
    ONLY_FIELD_NUMBER: _ClassVar[int]
    camera_id: str
    limit: int
    only: str
    def __init__(self, camera_id: _Optional[str] = ..., limit: _Optional[int] = ..., only: _Optional[str] = ...) -> None: ...

class CameraHealth(_message.Message):
    __slots__ = ("camera_id", "frames", "fov_given", "fov_detected", "fov_fallback", "fallback_rate", "fisheye", "fov_circle", "estimated_fov_circle", "drift_px", "max_drift_px", "drifted", "drifted_at", "mean_confidence_beyond_fov", "latency_ms", "first_seen", "last_seen")
    CAMERA_ID_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    FOV_GIVEN_FIELD_NUMBER: _ClassVar[int]
    FOV_DETECTED_FIELD_NUMBER: _ClassVar[int]
    FOV_FALLBACK_FIELD_NUMBER: _ClassVar[int]
    FALLBACK_RATE_FIELD_NUMBER: _ClassVar[int]
    FISHEYE_FIELD_NUMBER: _ClassVar[int]
    FOV_CIRCLE_FIELD_NUMBER: _ClassVar[int]
    ESTIMATED_FOV_CIRCLE_FIELD_NUMBER: _ClassVar[int]
    DRIFT_PX_FIELD_NUMBER: _ClassVar[int]
    MAX_DRIFT_PX_FIELD_NUMBER: _ClassVar[int]
    DRIFTED_FIELD_NUMBER: _ClassVar[int]
    DRIFTED_AT_FIELD_NUMBER: _ClassVar[int]
    MEAN_CONFIDENCE_BEYOND_FOV_FIELD_NUMBER: _ClassVar[int]
    LATENCY_MS_FIELD_NUMBER: _ClassVar[int]
    FIRST_SEEN_FIELD_NUMBER: _ClassVar[int]
    LAST_SEEN_FIELD_NUMBER: _ClassVar[int]
    camera_id: str
    frames: int
    fov_given: int
    fov_detected: int
    fov_fallback: int
    fallback_rate: float
    fisheye: bool
    fov_circle: FovCircle
    estimated_fov_circle: FovCircle
    drift_px: float
    max_drift_px: float
    drifted: bool
    drifted_at: float
    mean_confidence_beyond_fov: float
    latency_ms: float
    first_seen: float
    last_seen: float
    def __init__(self, camera_id: _Optional[str] = ..., frames: _Optional[int] = ..., fov_given: _Optional[int] = ..., fov_detected: _Optional[int] = ..., fov_fallback: _Optional[int] = ..., fallback_rate: _Optional[float] = ..., fisheye: _Optional[bool] = ..., fov_circle: _Optional[_Union[FovCircle, _Mapping]] = ..., estimated_fov_circle: _Optional[_Union[FovCircle, _Mapping]] = ..., drift_px: _Optional[float] = ..., max_drift_px: _Optional[float] = ..., drifted: _Optional[bool] = ..., drifted_at: _Optional[float] = ..., mean_confidence_beyond_fov: _Optional[float] = ..., latency_ms: _Optional[float] = ..., first_seen: _Optional[float] = ..., last_seen: _Optional[float] = ...) -> None: ...

class CameraHealthList(_message.Message):
    __slots__ = ("tracked", "max_cameras", "drifted", "not_fisheye", "cameras")
    TRACKED_FIELD_NUMBER: _ClassVar[int]
    MAX_CAMERAS_FIELD_NUMBER: _ClassVar[int]
    DRIFTED_FIELD_NUMBER: _ClassVar[int]
    NOT_FISHEYE_FIELD_NUMBER: _ClassVar[int]
    CAMERAS_FIELD_NUMBER: _ClassVar[int]
    tracked: int
    max_cameras: int
    drifted: int
    not_fisheye: int
    cameras: _containers.RepeatedCompositeFieldContainer[CameraHealth]
    def __init__(self, tracked: _Optional[int] = ..., max_cameras: _Optional[int] = ..., drifted: _Optional[int] = ..., not_fisheye: _Optional[int] = ..., cameras: _Optional[_Iterable[_Union[CameraHealth, _Mapping]]] = ...) -> None: ...
