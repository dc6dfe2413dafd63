"""FishDreamer as an Open Inference Protocol (KServe v2) model, free of any transport.

The REST (:mod:`service.http.v2`) and gRPC (:mod:`service.grpc.v2`) front ends turn their wire
format into an :class:`InferRequest` and back; everything the protocol means for this model lives
here: its metadata and Triton-style config, the checks a request passes before any work, the N
frames a batch of N becomes in the shared batcher, and the output tensors.

Contract: input ``IMAGE`` (BYTES, one encoded image per batch element, shape ``[N]`` or ``[N, 1]``),
optional ``FOV_CIRCLE`` (FP32 ``[3]`` for every element, or ``[N, 3]``: cx, cy, r in input pixels);
request parameters ``include_confidence`` / ``include_label`` / ``include_source`` (bool, as ``POST /complete``);
outputs ``COMPLETED_IMAGE``, ``LABEL``, ``LABEL_COLOR``, ``CONFIDENCE``, ``SOURCE``: BYTES ``[N]`` of PNGs, or
with the output parameter ``format: "raw"`` UINT8 ``[N, H, W(, 3)]`` (or the request parameter ``format``, the
default of every output: tritonclient's ``InferRequestedOutput`` cannot carry output parameters); request parameter
``require_fov`` (bool) refuses frames with no fisheye border, as ``POST /complete``; ``camera_id`` (string) names
the camera every element comes from (one cached FoV circle, one camera health record); the response parameter
``frames`` is JSON: per element its size, FoV circle and metrics (:class:`FrameMetrics`' shape).
"""

from __future__ import annotations

import asyncio
import json
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from model.errors import FovError
from service.core.errors import ErrorCode, ServiceError
from service.core.pipeline import CompletionRequest, CompletionResult, OutputOptions, checked_fov_circle
from service.core.serving import classify

MODEL_NAME = "fishdreamer"
MODEL_VERSION = "1"
SERVER_NAME = "fishdreamer"
SERVER_VERSION = "1.0"
EXTENSIONS = ("binary_tensor_data", "model_configuration")

IMAGE = "IMAGE"
FOV_CIRCLE = "FOV_CIRCLE"
MAX_CAMERA_ID_LENGTH = 128  # as POST /complete's camera_id
# v2 output name → the pipeline's output name, in the order outputs are returned by default.
OUTPUTS = {
    "COMPLETED_IMAGE": "completed_image",
    "LABEL": "label",
    "LABEL_COLOR": "label_color",
    "CONFIDENCE": "confidence",
    "SOURCE": "source",
}
OPT_IN = {"CONFIDENCE": "include_confidence", "SOURCE": "include_source"}  # outputs left out by default
FORMATS = ("png", "raw")
NUMPY_DTYPES = {
    "BOOL": np.bool_,
    "UINT8": np.uint8,
    "UINT16": np.uint16,
    "UINT32": np.uint32,
    "UINT64": np.uint64,
    "INT8": np.int8,
    "INT16": np.int16,
    "INT32": np.int32,
    "INT64": np.int64,
    "FP16": np.float16,
    "FP32": np.float32,
    "FP64": np.float64,
}
DATATYPES = (*NUMPY_DTYPES, "BYTES", "BF16")


@dataclass
class Tensor:
    """An input or output tensor: BYTES as a list of elements, every other datatype as an array of its shape."""

    name: str
    datatype: str
    shape: list[int]
    data: list[bytes] | np.ndarray
    parameters: dict[str, Any] = field(default_factory=dict)


@dataclass
class RequestedOutput:
    name: str
    parameters: dict[str, Any] = field(default_factory=dict)


@dataclass
class InferRequest:
    model_name: str
    model_version: str = ""
    id: str = ""
    parameters: dict[str, Any] = field(default_factory=dict)
    inputs: list[Tensor] = field(default_factory=list)
    outputs: list[RequestedOutput] = field(default_factory=list)  # empty: the default outputs


@dataclass
class InferResponse:
    model_name: str
    model_version: str
    id: str
    parameters: dict[str, Any]
    outputs: list[Tensor]


def bad_request(detail: str) -> ServiceError:
    return ServiceError(ErrorCode.BAD_REQUEST, detail)


# --- the raw tensor format (HTTP binary data extension, gRPC raw_*_contents) --------------------
# Bounds checked before a shape is multiplied or printed: its length and its product are the caller's to choose.
MAX_DIMS = 8  # this model's tensors have one or two; Triton's have at most a handful
MAX_DIM = 2**63 - 1  # a dimension is an int64 on the wire (gRPC), so in JSON too
MAX_ELEMENTS = 2**40  # far beyond any body: a product past it is refused without being finished


def check_shape(name: str, shape: Sequence[int]) -> None:
    """Refuse a shape whose length or dimensions no tensor of this server can have (before any work on it)."""
    if len(shape) > MAX_DIMS:
        raise bad_request(f"input {name}: shape has {len(shape)} dimensions; a tensor has at most {MAX_DIMS}")
    for index, dim in enumerate(shape):
        if not 0 <= dim <= MAX_DIM:
            raise bad_request(f"input {name}: shape dimension {index} is not in 0 .. 2^63-1 (int64, not negative)")


def element_count(shape: Sequence[int], name: str = "") -> int:
    check_shape(name, shape)
    count = 1
    for dim in shape:
        count *= dim
        if count > MAX_ELEMENTS:  # stop before a product of huge dimensions grows (and is printed)
            raise bad_request(f"input {name}: shape {list(shape)} describes more than 2^40 elements")
    return count


def tensor_from_raw(name: str, datatype: str, shape: list[int], raw: bytes) -> Tensor:
    """One tensor from its raw bytes: little-endian, row major; a BYTES element is a uint32 length + bytes."""
    count = element_count(shape, name)
    if datatype == "BYTES":
        elements: list[bytes] = []
        offset = 0
        view = memoryview(raw)
        while offset < len(raw):
            if offset + 4 > len(raw):
                raise bad_request(f"input {name}: BYTES data ends inside an element's 4-byte length")
            (length,) = struct.unpack_from("<I", raw, offset)
            offset += 4
            if offset + length > len(raw):
                raise bad_request(
                    f"input {name}: a BYTES element claims {length} bytes, only {len(raw) - offset} follow"
                )
            elements.append(bytes(view[offset : offset + length]))
            offset += length
        if len(elements) != count:
            raise bad_request(f"input {name}: shape {shape} needs {count} elements, the data holds {len(elements)}")
        return Tensor(name, datatype, shape, elements)
    dtype = _numpy_dtype(name, datatype)
    expected = count * np.dtype(dtype).itemsize
    if len(raw) != expected:
        raise bad_request(f"input {name}: shape {shape} of {datatype} needs {expected} bytes, got {len(raw)}")
    return Tensor(name, datatype, shape, np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<")).reshape(shape))


def tensor_from_list(name: str, datatype: str, shape: list[int], values: Sequence[Any]) -> Tensor:
    """One tensor from a flat (or nested, for JSON) list of values; BYTES values must already be bytes."""
    count = element_count(shape, name)
    if datatype == "BYTES":
        if len(values) != count or not all(isinstance(v, bytes) for v in values):
            raise bad_request(f"input {name}: shape {shape} needs {count} BYTES elements, got {len(values)}")
        return Tensor(name, datatype, shape, list(values))
    dtype = _numpy_dtype(name, datatype)
    try:
        array = np.asarray(values, dtype=dtype).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        raise bad_request(f"input {name}: the data are not all {datatype} numbers in its range") from None
    if array.size != count:
        raise bad_request(f"input {name}: shape {shape} needs {count} elements, the data holds {array.size}")
    return Tensor(name, datatype, shape, array.reshape(shape))


def tensor_to_raw(tensor: Tensor) -> bytes:
    if tensor.datatype == "BYTES":
        return b"".join(struct.pack("<I", len(element)) + element for element in tensor.data)
    return np.ascontiguousarray(tensor.data).astype(np.dtype(tensor.data.dtype).newbyteorder("<")).tobytes()


def _numpy_dtype(name: str, datatype: str) -> Any:
    if datatype not in NUMPY_DTYPES:
        raise bad_request(f"input {name}: datatype {datatype!r} is not one of {', '.join(DATATYPES)}")
    return NUMPY_DTYPES[datatype]


# --- metadata and config -------------------------------------------------------------------------
def check_model(name: str, version: str = "") -> None:
    """NOT_FOUND unless the request names this model (and, if any, its one version)."""
    if name != MODEL_NAME:
        raise ServiceError(ErrorCode.NOT_FOUND, f"unknown model {name!r}; this server serves {MODEL_NAME!r}")
    if version not in ("", MODEL_VERSION):
        detail = f"unknown version {version!r} of model {MODEL_NAME!r}; its only version is {MODEL_VERSION!r}"
        raise ServiceError(ErrorCode.NOT_FOUND, detail)


def server_metadata() -> dict[str, Any]:
    return {"name": SERVER_NAME, "version": SERVER_VERSION, "extensions": list(EXTENSIONS)}


def model_metadata(model_info: dict[str, Any]) -> dict[str, Any]:
    return {
        "name": MODEL_NAME,
        "versions": [MODEL_VERSION],
        "platform": f"fishdreamer_{model_info['runtime']}",
        "inputs": [
            {"name": IMAGE, "datatype": "BYTES", "shape": [-1]},
            {"name": FOV_CIRCLE, "datatype": "FP32", "shape": [-1, 3]},
        ],
        "outputs": [{"name": name, "datatype": "BYTES", "shape": [-1]} for name in OUTPUTS],
    }


def model_config(model_info: dict[str, Any]) -> dict[str, Any]:
    """Triton's model configuration of the served model (its JSON form; gRPC parses it into ModelConfig)."""
    batching = model_info["batching"]
    scalar_per_element = {"dims": [1], "reshape": {"shape": []}}  # Triton's idiom: one value per batch element
    return {
        "name": MODEL_NAME,
        "platform": f"fishdreamer_{model_info['runtime']}",
        "backend": "fishdreamer",
        "max_batch_size": batching["max_batch_size"],
        "input": [
            {"name": IMAGE, "data_type": "TYPE_STRING", "format": "FORMAT_NONE", **scalar_per_element},
            {"name": FOV_CIRCLE, "data_type": "TYPE_FP32", "format": "FORMAT_NONE", "dims": [3], "optional": True},
        ],
        "output": [{"name": name, "data_type": "TYPE_STRING", **scalar_per_element} for name in OUTPUTS],
        "dynamic_batching": {
            "preferred_batch_size": [batching["max_batch_size"]],
            "max_queue_delay_microseconds": round(batching["max_batch_delay_ms"] * 1000),
        },
        "instance_group": [
            {
                "name": MODEL_NAME,
                "kind": "KIND_GPU" if model_info["device"].startswith("cuda") else "KIND_CPU",
                "count": 1,
            }
        ],
        "parameters": {
            key: {"string_value": str(value)}
            for key, value in (
                ("variant", model_info["variant"]),
                ("input_size", model_info["input_size"]),
                ("device", model_info["device"]),
                ("precision", model_info["precision"]),
                ("max_queue", batching["max_queue"]),
                ("output_formats", "png (BYTES, default), raw (UINT8): output parameter 'format'"),
                ("classes", json.dumps([c["name"] for c in model_info["classes"]])),
            )
        },
    }


# --- a request's plan: checks first, then N frames --------------------------------------------
@dataclass
class InferPlan:
    frames: list[CompletionRequest]
    outputs: list[tuple[str, bool]]  # (v2 output name, raw) in response order
    timeout_s: float | None


def _bool_parameter(parameters: dict[str, Any], name: str, default: bool) -> bool:
    value = parameters.get(name, default)
    if not isinstance(value, bool):
        raise ServiceError(ErrorCode.INVALID_REQUEST, f"request parameter {name} must be a bool, got {value!r}")
    return value


def _camera_id_parameter(parameters: dict[str, Any]) -> str | None:
    """The request parameter ``camera_id`` (every element is a frame of that camera: one FoV cache, one health)."""
    value = parameters.get("camera_id")
    if value is None:
        return None
    if not isinstance(value, str) or not 1 <= len(value) <= MAX_CAMERA_ID_LENGTH:
        raise ServiceError(
            ErrorCode.INVALID_REQUEST,
            f"request parameter camera_id must be a string of 1 to {MAX_CAMERA_ID_LENGTH} characters, "
            f"got {str(value)[:40]!r}",
        )
    return value


# The model's inputs and their one datatype each: checked before any input's data is decoded, so a mistake is
# answered with the name or datatype to fix rather than with what its data lack (not base64, not FP32 numbers)
INPUT_DATATYPES = {IMAGE: ("BYTES", "one encoded image per batch element"), FOV_CIRCLE: ("FP32", "cx, cy, r in pixels")}


def check_input_names(inputs: list[tuple[str, str]]) -> None:
    """400 / INVALID_ARGUMENT for an unknown, repeated or mistyped input, given as (name, datatype) pairs."""
    seen: set[str] = set()
    for name, datatype in inputs:
        if name not in INPUT_DATATYPES:
            raise bad_request(f"unknown input {name!r}; the inputs are {' and '.join(INPUT_DATATYPES)}")
        if name in seen:
            raise bad_request(f"input {name} is given twice")
        seen.add(name)
        wanted, meaning = INPUT_DATATYPES[name]
        if datatype != wanted:
            raise bad_request(f"input {name} must be {wanted} ({meaning}), not {datatype}")


def plan_request(request: InferRequest, max_batch_size: int) -> InferPlan:
    """Every check a request passes before any decoding or inference; the frames it becomes."""
    check_model(request.model_name, request.model_version)
    check_input_names([(tensor.name, tensor.datatype) for tensor in request.inputs])
    by_name = {tensor.name: tensor for tensor in request.inputs}
    if IMAGE not in by_name:
        raise bad_request(f"missing input {IMAGE} (BYTES, one encoded image per batch element)")
    images = _image_elements(by_name[IMAGE], max_batch_size)
    circles = _fov_circles(by_name.get(FOV_CIRCLE), len(images))
    included = {flag: _bool_parameter(request.parameters, flag, False) for flag in OPT_IN.values()}
    include_label = _bool_parameter(request.parameters, "include_label", True)
    default_format = request.parameters.get("format", "png")  # for clients that cannot set output parameters
    if default_format not in FORMATS:
        raise bad_request(f"request parameter format={default_format!r}; use 'png' or 'raw' (UINT8)")
    require_fov = request.parameters.get("require_fov")
    if require_fov is not None:
        require_fov = _bool_parameter(request.parameters, "require_fov", False)
    outputs = _requested_outputs(request.outputs, included, include_label, default_format)
    names = {OUTPUTS[name] for name, _ in outputs}
    options = OutputOptions(
        include_completed="completed_image" in names,
        include_label="label" in names or "label_color" in names,
        include_label_color="label_color" in names,
        include_confidence="confidence" in names,
        include_source="source" in names,
        raw=frozenset(OUTPUTS[name] for name, raw in outputs if raw),
    )
    timeout_s = _timeout_s(request.parameters.get("timeout"))
    camera_id = _camera_id_parameter(request.parameters)
    frames = [
        CompletionRequest(image=image, fov_circle=circle, outputs=options, require_fov=require_fov, camera_id=camera_id)
        for image, circle in zip(images, circles, strict=True)
    ]
    return InferPlan(frames, outputs, timeout_s)


MAX_TIMEOUT_US = 10**15  # ~32 years: anything longer means "no deadline but the server's"


def _timeout_s(timeout: Any) -> float | None:
    """Triton's ``timeout`` parameter (microseconds) in seconds; None for none, a non-positive or absurd one."""
    if isinstance(timeout, bool) or not isinstance(timeout, int | float):
        return None
    if not 0 < timeout < MAX_TIMEOUT_US:  # compared before float(): a 400-digit int overflows it; NaN fails too
        return None
    return float(timeout) / 1e6


def _image_elements(tensor: Tensor, max_batch_size: int) -> list[bytes]:
    if len(tensor.shape) not in (1, 2) or (len(tensor.shape) == 2 and tensor.shape[1] != 1):
        raise bad_request(f"input {IMAGE} has shape {tensor.shape}; send [N] or [N, 1] (one image per element)")
    count = tensor.shape[0]
    if count < 1:
        raise bad_request(f"input {IMAGE} holds no image; send at least one")
    if count > max_batch_size:
        raise bad_request(
            f"a batch of {count} images is more than this model's max_batch_size {max_batch_size}; split the request"
        )
    for index, element in enumerate(tensor.data):
        if not element:
            raise ServiceError(ErrorCode.EMPTY_BODY, f"input {IMAGE} element {index} is empty; send the image bytes")
    return list(tensor.data)


def _fov_circles(tensor: Tensor | None, count: int) -> list[Any]:
    if tensor is None:
        return [None] * count
    if list(tensor.shape) == [3]:
        rows = [tensor.data] * count
    elif len(tensor.shape) == 2 and tensor.shape[1] == 3 and tensor.shape[0] in (1, count):
        rows = list(tensor.data) * (count if tensor.shape[0] == 1 else 1)
    else:
        raise bad_request(f"input {FOV_CIRCLE} has shape {tensor.shape}; send [3] (every image) or [{count}, 3]")
    try:
        return [checked_fov_circle(float(row[0]), float(row[1]), float(row[2])) for row in rows]
    except FovError as exc:
        raise ServiceError(ErrorCode.INVALID_FOV_CIRCLE, str(exc)) from None


def _requested_outputs(
    requested: list[RequestedOutput], included: dict[str, bool], include_label: bool, default_format: str = "png"
) -> list[tuple[str, bool]]:
    if not requested:
        defaults = [
            name
            for name in OUTPUTS
            if (include_label or name not in ("LABEL", "LABEL_COLOR")) and included.get(OPT_IN.get(name, ""), True)
        ]
        return [(name, default_format == "raw") for name in defaults]
    outputs = []
    for output in requested:
        if output.name not in OUTPUTS:
            raise bad_request(f"unknown output {output.name!r}; the outputs are {', '.join(OUTPUTS)}")
        form = output.parameters.get("format", default_format)
        if form not in FORMATS:
            raise bad_request(f"output {output.name}: parameter format={form!r}; use 'png' or 'raw' (UINT8)")
        if any(name == output.name for name, _ in outputs):
            raise bad_request(f"output {output.name} is asked for twice")
        outputs.append((output.name, form == "raw"))
    return outputs


# --- running it, and the answer ------------------------------------------------------------------
async def run_frames(complete: Any, frames: list[CompletionRequest]) -> list[CompletionResult]:
    """Every frame through ``complete`` at once (they share the batcher); the first failure cancels the rest."""
    tasks = [asyncio.ensure_future(complete(frame)) for frame in frames]
    try:
        _, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_EXCEPTION)
    except BaseException:
        for task in tasks:
            task.cancel()
        raise
    failed = next((task for task in tasks if task.done() and not task.cancelled() and task.exception()), None)
    if failed is not None:
        for task in pending:
            task.cancel()
        await asyncio.gather(*pending, return_exceptions=True)
        error = failed.exception()
        if len(frames) == 1:
            raise error  # type: ignore[misc]
        known = classify(error)  # a batch fails whole: its caller must learn which element to fix
        raise ServiceError(known.code, f"element {tasks.index(failed)}: {known.detail}", known.retry_after_s) from None
    return [task.result() for task in tasks]


def build_response(request: InferRequest, plan: InferPlan, results: list[CompletionResult]) -> InferResponse:
    outputs = [_output_tensor(name, raw, results) for name, raw in plan.outputs]
    frames = [
        {
            "width": result.width,
            "height": result.height,
            "fov_circle": {"cx": result.fov_circle.cx, "cy": result.fov_circle.cy, "r": result.fov_circle.r},
            "metrics": result.metrics.model_dump(mode="json"),
        }
        for result in results
    ]
    parameters = {"frames": json.dumps(frames, separators=(",", ":")), "request_id": results[0].request_id}
    return InferResponse(MODEL_NAME, MODEL_VERSION, request.id, parameters, outputs)


def _output_tensor(name: str, raw: bool, results: list[CompletionResult]) -> Tensor:
    key = OUTPUTS[name]
    if not raw:
        return Tensor(name, "BYTES", [len(results)], [getattr(r.outputs, f"{key}_png") for r in results])
    arrays = [r.outputs.arrays[key] for r in results]
    if len({a.shape for a in arrays}) != 1:
        sizes = ", ".join(f"{a.shape[1]}x{a.shape[0]}" for a in arrays)
        raise bad_request(
            f"output {name} as raw UINT8 needs every image of the batch the same size (got {sizes}); "
            "ask for PNG or send one size per request"
        )
    stacked = np.stack(arrays)
    return Tensor(name, "UINT8", list(stacked.shape), stacked)
