"""``inference.GRPCInferenceService`` (KServe v2 over gRPC): thin translation onto :mod:`service.core.v2_contract`."""

from __future__ import annotations

import asyncio
from typing import Any

import grpc
from fishdreamer_client.grpc_gen import grpc_service_pb2 as pb
from fishdreamer_client.grpc_gen import grpc_service_pb2_grpc as pb_grpc
from google.protobuf import json_format

from service.core import v2_contract as v2
from service.core.errors import ServiceError
from service.core.serving import ServingCore, classify
from service.grpc.status import abort_with, grpc_status_of

SERVICE_NAME = pb.DESCRIPTOR.services_by_name["GRPCInferenceService"].full_name  # "inference.GRPCInferenceService"
METHOD_INFER = f"/{SERVICE_NAME}/ModelInfer"
# InferTensorContents field holding each datatype's values when raw_input_contents is not used.
CONTENTS_FIELD = {
    "BOOL": "bool_contents",
    "INT8": "int_contents",
    "INT16": "int_contents",
    "INT32": "int_contents",
    "INT64": "int64_contents",
    "UINT8": "uint_contents",
    "UINT16": "uint_contents",
    "UINT32": "uint_contents",
    "UINT64": "uint64_contents",
    "FP32": "fp32_contents",
    "FP64": "fp64_contents",
    "BYTES": "bytes_contents",
}


def parameter_value(parameter: pb.InferParameter) -> Any:
    choice = parameter.WhichOneof("parameter_choice")
    return None if choice is None else getattr(parameter, choice)


def set_parameter(parameter: pb.InferParameter, value: Any) -> None:
    if isinstance(value, bool):
        parameter.bool_param = value
    elif isinstance(value, int):
        parameter.int64_param = value
    elif isinstance(value, float):
        parameter.double_param = value
    else:
        parameter.string_param = str(value)


def check_input_headers(message: pb.ModelInferRequest) -> None:
    """INVALID_ARGUMENT for an unknown, repeated or mistyped input, or one whose data are both in
    ``contents`` and in ``raw_input_contents`` (the protocol forbids both), before any data is decoded."""
    v2.check_input_names([(tensor.name, tensor.datatype) for tensor in message.inputs])
    for tensor in message.inputs:
        if message.raw_input_contents and tensor.HasField("contents"):
            given = [field.name for field, _ in tensor.contents.ListFields()]
            if given:
                raise v2.bad_request(
                    f"input {tensor.name}: its data are in both contents.{given[0]} and raw_input_contents; "
                    "send them in one: raw_input_contents (one entry per input, in order) or contents"
                )


def to_infer_request(message: pb.ModelInferRequest) -> v2.InferRequest:
    raw = list(message.raw_input_contents)
    if raw and len(raw) != len(message.inputs):
        raise v2.bad_request(
            f"raw_input_contents has {len(raw)} entries for {len(message.inputs)} inputs; give one per input, in order"
        )
    check_input_headers(message)  # names, datatypes and where the data are, before any input's data
    inputs = []
    for index, tensor in enumerate(message.inputs):
        shape = list(tensor.shape)
        if raw:
            inputs.append(v2.tensor_from_raw(tensor.name, tensor.datatype, shape, raw[index]))
            continue
        field = CONTENTS_FIELD.get(tensor.datatype)
        if field is None:
            raise v2.bad_request(
                f"input {tensor.name}: datatype {tensor.datatype!r} is not one of "
                f"{', '.join(v2.DATATYPES)} (FP16/BF16 only in raw_input_contents)"
            )
        values = list(getattr(tensor.contents, field))
        inputs.append(v2.tensor_from_list(tensor.name, tensor.datatype, shape, values))
    return v2.InferRequest(
        model_name=message.model_name,
        model_version=message.model_version,
        id=message.id,
        parameters={key: parameter_value(value) for key, value in message.parameters.items()},
        inputs=inputs,
        outputs=[
            v2.RequestedOutput(o.name, {k: parameter_value(v) for k, v in o.parameters.items()})
            for o in message.outputs
        ],
    )


def to_infer_response(response: v2.InferResponse) -> pb.ModelInferResponse:
    message = pb.ModelInferResponse(
        model_name=response.model_name, model_version=response.model_version, id=response.id
    )
    for key, value in response.parameters.items():
        set_parameter(message.parameters[key], value)
    for tensor in response.outputs:
        message.outputs.add(name=tensor.name, datatype=tensor.datatype, shape=tensor.shape)
        message.raw_output_contents.append(v2.tensor_to_raw(tensor))
    return message


def _tensor_metadata(entries: list[dict[str, Any]]) -> list[pb.ModelMetadataResponse.TensorMetadata]:
    return [pb.ModelMetadataResponse.TensorMetadata(**entry) for entry in entries]


class InferenceServicer(pb_grpc.GRPCInferenceServiceServicer):
    """Health, metadata, config and inference of the one FishDreamer model over the v2 gRPC protocol."""

    def __init__(self, core: ServingCore) -> None:
        self.core = core

    async def _answer(self, context: grpc.aio.ServicerContext, build: Any) -> Any:
        try:
            return build()
        except ServiceError as error:
            await abort_with(context, error)
        except Exception as exc:
            await abort_with(context, classify(exc))

    async def ServerLive(self, request: pb.ServerLiveRequest, context: grpc.aio.ServicerContext) -> Any:
        return pb.ServerLiveResponse(live=True)

    async def ServerReady(self, request: pb.ServerReadyRequest, context: grpc.aio.ServicerContext) -> Any:
        return pb.ServerReadyResponse(ready=self.core.ready)

    async def ModelReady(self, request: pb.ModelReadyRequest, context: grpc.aio.ServicerContext) -> Any:
        def build() -> pb.ModelReadyResponse:
            v2.check_model(request.name, request.version)
            return pb.ModelReadyResponse(ready=self.core.ready)

        return await self._answer(context, build)

    async def ServerMetadata(self, request: pb.ServerMetadataRequest, context: grpc.aio.ServicerContext) -> Any:
        return pb.ServerMetadataResponse(**v2.server_metadata())

    async def ModelMetadata(self, request: pb.ModelMetadataRequest, context: grpc.aio.ServicerContext) -> Any:
        def build() -> pb.ModelMetadataResponse:
            v2.check_model(request.name, request.version)
            metadata = v2.model_metadata(self.core.model_info())
            return pb.ModelMetadataResponse(
                name=metadata["name"],
                versions=metadata["versions"],
                platform=metadata["platform"],
                inputs=_tensor_metadata(metadata["inputs"]),
                outputs=_tensor_metadata(metadata["outputs"]),
            )

        return await self._answer(context, build)

    async def ModelConfig(self, request: pb.ModelConfigRequest, context: grpc.aio.ServicerContext) -> Any:
        def build() -> pb.ModelConfigResponse:
            v2.check_model(request.name, request.version)
            response = pb.ModelConfigResponse()
            json_format.ParseDict(v2.model_config(self.core.model_info()), response.config)
            return response

        return await self._answer(context, build)

    async def ModelInfer(self, request: pb.ModelInferRequest, context: grpc.aio.ServicerContext) -> Any:
        try:
            with self.core.handling(
                transport="grpc",
                route=METHOD_INFER,
                request_id=request.id or None,
                status_of=grpc_status_of,
                trace_carrier=self.core.tracing and dict(context.invocation_metadata() or ()),
            ) as handled:
                v2.check_model(request.model_name, request.model_version)
                # proportional to the message (up to max_body_bytes of values): off the event loop
                infer_request, plan = await asyncio.to_thread(_request_and_plan, request, self.core.max_batch_size)
                handled.admit_frames(len(plan.frames))
                deadline = self.core.deadline_after(_shorter(context.time_remaining(), plan.timeout_s))
                for frame in plan.frames:
                    frame.deadline = deadline
                results = await v2.run_frames(handled.complete, plan.frames)
                return to_infer_response(v2.build_response(infer_request, plan, results))
        except ServiceError as error:
            await abort_with(context, error, error.request_id)


def _request_and_plan(message: pb.ModelInferRequest, max_batch_size: int) -> tuple[v2.InferRequest, v2.InferPlan]:
    infer_request = to_infer_request(message)
    return infer_request, v2.plan_request(infer_request, max_batch_size)


def _shorter(a: float | None, b: float | None) -> float | None:
    given = [x for x in (a, b) if x is not None]
    return min(given) if given else None
