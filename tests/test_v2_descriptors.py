"""Our proto/inference/*.proto say what the tritonclient wheel's generated descriptors say, field by field.

Names and numbers are wire facts: a field that differs here silently garbles every message a
Triton client sends. Ours may leave fields and methods out (the wire format allows it), never change one.
"""

from __future__ import annotations

import pytest
from google.protobuf.descriptor import Descriptor, EnumDescriptor, FieldDescriptor

tritonclient_grpc = pytest.importorskip("tritonclient.grpc")

from fishdreamer_client.grpc_gen import grpc_service_pb2, model_config_pb2  # noqa: E402

THEIRS = (tritonclient_grpc.service_pb2.DESCRIPTOR, tritonclient_grpc.model_config_pb2.DESCRIPTOR)
OURS = (grpc_service_pb2.DESCRIPTOR, model_config_pb2.DESCRIPTOR)
SERVED_METHODS = {
    "ServerLive",
    "ServerReady",
    "ModelReady",
    "ServerMetadata",
    "ModelMetadata",
    "ModelInfer",
    "ModelConfig",
}


def _theirs(full_name: str) -> Descriptor:
    for file in THEIRS:
        found = file.pool.FindMessageTypeByName(full_name)
        if found is not None:
            return found
    raise KeyError(full_name)


def _all_messages(descriptor: Descriptor) -> list[Descriptor]:
    found = [descriptor]
    for nested in descriptor.nested_types:
        found.extend(_all_messages(nested))
    return found


OUR_MESSAGES = [m for file in OURS for top in file.message_types_by_name.values() for m in _all_messages(top)]
OUR_ENUMS = [e for file in OURS for e in file.enum_types_by_name.values()] + [
    e for m in OUR_MESSAGES for e in m.enum_types
]


def _field_facts(field: FieldDescriptor) -> tuple:
    return (
        field.number,
        field.type,
        field.is_repeated,
        field.message_type.full_name if field.message_type else None,
        field.enum_type.full_name if field.enum_type else None,
        field.containing_oneof.name if field.containing_oneof else None,
        field.json_name,
    )


def test_package_and_files_are_the_inference_package():
    assert {file.package for file in OURS} == {file.package for file in THEIRS} == {"inference"}


@pytest.mark.parametrize("ours", OUR_MESSAGES, ids=lambda m: m.full_name)
def test_every_field_of_every_message_matches_tritonclient(ours: Descriptor):
    theirs = _theirs(ours.full_name)
    for field in ours.fields:
        assert field.name in theirs.fields_by_name, f"{ours.full_name}.{field.name} is not in tritonclient's"
        assert _field_facts(field) == _field_facts(theirs.fields_by_name[field.name]), f"{ours.full_name}.{field.name}"
    assert ours.GetOptions().map_entry == theirs.GetOptions().map_entry


def test_messages_that_must_be_complete_are():
    """The messages a client builds or reads in full: a missing field there would lose data."""
    complete = [m for m in OUR_MESSAGES if m.file is grpc_service_pb2.DESCRIPTOR]
    for ours in complete:
        assert set(ours.fields_by_name) == set(_theirs(ours.full_name).fields_by_name), ours.full_name


@pytest.mark.parametrize("ours", OUR_ENUMS, ids=lambda e: e.full_name)
def test_every_enum_value_matches_tritonclient(ours: EnumDescriptor):
    theirs = THEIRS[1].pool.FindEnumTypeByName(ours.full_name)
    assert {v.name: v.number for v in ours.values}.items() <= {v.name: v.number for v in theirs.values}.items()


def test_the_service_and_its_methods_match_tritonclient():
    ours = grpc_service_pb2.DESCRIPTOR.services_by_name["GRPCInferenceService"]
    theirs = tritonclient_grpc.service_pb2.DESCRIPTOR.services_by_name["GRPCInferenceService"]
    assert ours.full_name == theirs.full_name == "inference.GRPCInferenceService"
    assert set(ours.methods_by_name) == SERVED_METHODS
    for method in ours.methods:
        other = theirs.methods_by_name[method.name]
        assert (method.input_type.full_name, method.output_type.full_name) == (
            other.input_type.full_name,
            other.output_type.full_name,
        )
        assert (method.client_streaming, method.server_streaming) == (other.client_streaming, other.server_streaming)


def test_a_message_serialised_by_tritonclient_parses_identically_with_ours():
    theirs = tritonclient_grpc.service_pb2.ModelInferRequest(
        model_name="fishdreamer", id="r-1", raw_input_contents=[b"\x03\x00\x00\x00abc"]
    )
    tensor = theirs.inputs.add(name="IMAGE", datatype="BYTES", shape=[1])
    tensor.parameters["binary_data_size"].int64_param = 7
    theirs.parameters["include_confidence"].bool_param = True
    theirs.outputs.add(name="LABEL").parameters["format"].string_param = "raw"
    ours = grpc_service_pb2.ModelInferRequest.FromString(theirs.SerializeToString())
    assert ours.SerializeToString(deterministic=True) == theirs.SerializeToString(deterministic=True)
    assert ours.outputs[0].parameters["format"].string_param == "raw" and ours.inputs[0].shape == [1]
