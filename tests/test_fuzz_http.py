"""schemathesis against the real server's own OpenAPI document: no 5xx, responses match the schema.

Every operation the app publishes is fuzzed (positive and negative generation: wrong types, missing
fields, random bodies and content types) against a real ``fishdreamer serve`` process on loopback.
Bounded by ``max_examples`` per operation; ``derandomize`` keeps CI reproducible.
"""

from __future__ import annotations

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.service_support import assert_observed_pixels_kept, fisheye_png

EXAMPLES = 60  # per operation and generation mode (operations without inputs have just one)
CHECKS = [status_code_conformance, content_type_conformance, response_schema_conformance]


@pytest.fixture(scope="module")
def server(shared_server):
    return shared_server


@pytest.fixture(scope="module")
def api_schema(server):
    return schemathesis.openapi.from_url(server.url + "/openapi.json")


def _published_operations() -> list[tuple[str, str, GenerationMode]]:
    """(path, method, mode) of every operation the app documents, read from the app itself at collection.

    Negative generation (invalid values, wrong types) needs inputs to break: only operations with a
    body or a parameter that is more than any string get it (a free-form path segment like the v2
    model name has no invalid value).
    """
    from service.core.serving import ServingCore
    from service.core.settings import ServiceSettings
    from service.http.app import create_app

    document = create_app(ServingCore(ServiceSettings())).openapi()
    operations = []
    for path, methods in document["paths"].items():
        for method, spec in methods.items():
            operations.append((path, method.upper(), GenerationMode.POSITIVE))
            if spec.get("requestBody") or any(_breakable(p.get("schema", {})) for p in spec.get("parameters", [])):
                operations.append((path, method.upper(), GenerationMode.NEGATIVE))
    return operations


def _breakable(schema: dict) -> bool:
    return schema.get("type") != "string" or bool(set(schema) - {"type", "title", "description"})


OPERATIONS = _published_operations()


def not_a_server_error(response: schemathesis.Response, case: schemathesis.Case) -> None:
    status = response.status_code
    assert status < 500, f"{case.method} {case.formatted_path} answered {status}: {response.text[:300]}"


def test_the_served_schema_is_the_one_fuzzed(api_schema) -> None:
    served = [(path, method.upper()) for path, methods in api_schema.raw_schema["paths"].items() for method in methods]
    assert sorted(served) == sorted({(path, method) for path, method, _ in OPERATIONS})


@pytest.mark.parametrize(("path", "method", "mode"), OPERATIONS, ids=[f"{m} {p} {g.value}" for p, m, g in OPERATIONS])
def test_operation_answers_within_its_schema(api_schema, server, path: str, method: str, mode: GenerationMode) -> None:
    operation = api_schema[path][method]

    @settings(
        max_examples=EXAMPLES,
        deadline=None,  # latency is the benches' business; a hang is caught by the call's timeout
        derandomize=True,
        suppress_health_check=list(HealthCheck),
        database=None,
    )
    @given(case=operation.as_strategy(generation_mode=mode))
    def fuzz(case: schemathesis.Case) -> None:
        response = case.call(base_url=server.url, timeout=30)
        not_a_server_error(response, case)
        if mode is GenerationMode.POSITIVE:  # negative cases may be answered outside the documented statuses
            case.validate_response(response, checks=CHECKS)
        else:
            case.validate_response(response, checks=[content_type_conformance, response_schema_conformance])

    fuzz()


@settings(
    max_examples=EXAMPLES // 2, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck), database=None
)
@given(data=st.data())
def test_real_images_with_fuzzed_parameters_answer_within_the_schema(api_schema, server, data) -> None:
    # Generated bodies are never decodable images; this reaches the 200 responses (JSON and image/png)
    # and the FoV checks, with schemathesis choosing the query parameters and headers.
    image = fisheye_png((64, 48), seed=data.draw(st.integers(0, 3)))
    strategy = api_schema["/complete"]["POST"].as_strategy(body=image, media_type="image/png")
    case = data.draw(strategy)
    response = case.call(base_url=server.url, timeout=30)
    not_a_server_error(response, case)
    case.validate_response(response, checks=CHECKS)
    if response.status_code == 200 and response.headers["content-type"] == "application/json":
        assert_observed_pixels_kept(response.json(), image)


def test_server_survived_the_fuzzing(server) -> None:
    assert server.process.poll() is None, server.log()
    assert httpx.get(server.url + "/readyz", timeout=5).status_code == 200
