"""v2 REST bodies sent with Content-Encoding: gzip and deflate inflate within the body limit; others are 415.

The shared server (max_body_bytes 1 MiB) with a real tritonclient's request_compression_algorithm, and raw
bodies for what a client library would not send: a gzip bomb, an unknown coding, a truncated stream.
"""

from __future__ import annotations

import gzip
import time
import zlib

import httpx
import numpy as np
import pytest

from service.core.errors import ErrorCode, ServiceError
from service.http import content_encoding
from tests.service_support import SHARED_MAX_BODY, fisheye_png

httpclient = pytest.importorskip("tritonclient.http")

MODEL = "fishdreamer"
INFER = f"/v2/models/{MODEL}/infer"


def _image_input(seed: int):
    tensor = httpclient.InferInput("IMAGE", [1], "BYTES")
    tensor.set_data_from_numpy(np.array([fisheye_png((64, 56), seed=seed)], dtype=np.object_))
    return [tensor]


@pytest.fixture(scope="module")
def client(shared_server):
    triton = httpclient.InferenceServerClient(shared_server.url.removeprefix("http://"), network_timeout=60)
    yield triton
    triton.close()


@pytest.mark.parametrize("algorithm", ["gzip", "deflate"])
def test_tritonclient_compressed_requests_answer_as_uncompressed_ones(client, algorithm):
    plain = client.infer(MODEL, _image_input(2400))
    packed = client.infer(MODEL, _image_input(2400), request_compression_algorithm=algorithm)
    for name in ("COMPLETED_IMAGE", "LABEL"):
        assert packed.as_numpy(name)[0] == plain.as_numpy(name)[0], name


def test_a_gzip_bomb_is_refused_after_inflating_no_more_than_the_limit(shared_server):
    bomb = gzip.compress(b"0" * (64 * SHARED_MAX_BODY), compresslevel=9)  # 64 MiB of JSON-ish text
    assert len(bomb) < SHARED_MAX_BODY // 8  # small on the wire: only the inflated size is over
    started = time.perf_counter()
    answer = httpx.post(shared_server.url + INFER, content=bomb, headers={"Content-Encoding": "gzip"}, timeout=30)
    assert answer.status_code == 413, answer.text
    assert f"inflates to over {SHARED_MAX_BODY} bytes" in answer.json()["error"]
    assert time.perf_counter() - started < 10


def test_an_unknown_coding_is_415_naming_what_is_accepted(shared_server):
    answer = httpx.post(shared_server.url + INFER, content=b"{}", headers={"Content-Encoding": "br"}, timeout=30)
    assert answer.status_code == 415
    assert "Content-Encoding 'br' is not accepted" in answer.json()["error"]
    assert answer.headers["Accept-Encoding"] == "gzip, deflate, identity"


def test_a_truncated_gzip_body_is_400(shared_server):
    truncated = gzip.compress(b'{"inputs": []}')[:-6]
    answer = httpx.post(shared_server.url + INFER, content=truncated, headers={"Content-Encoding": "gzip"}, timeout=30)
    assert answer.status_code == 400 and "truncated" in answer.json()["error"]


# --- the inflater on its own ------------------------------------------------------------------------
def test_inflate_undoes_each_coding_last_applied_first():
    body = b"x" * 5000
    assert content_encoding.inflate(gzip.compress(body), "gzip", 10_000) == body
    assert content_encoding.inflate(zlib.compress(body), "Deflate", 10_000) == body
    assert content_encoding.inflate(gzip.compress(zlib.compress(body)), "deflate, gzip", 10_000) == body
    assert content_encoding.inflate(gzip.compress(body[:10]) + gzip.compress(body[10:]), "gzip", 10_000) == body
    assert content_encoding.inflate(body, "identity", 10_000) == body


@pytest.mark.parametrize("chunks", [1, 3])
@pytest.mark.parametrize("extra", [-1, 0, 7])
def test_inflate_across_its_chunk_boundaries(chunks, extra):
    size = chunks * content_encoding.CHUNK + extra  # outputs ending just before, on and past a chunk
    body = (bytes(range(256)) * (size // 256 + 1))[:size]
    limit = 8 * content_encoding.CHUNK
    assert content_encoding.inflate(gzip.compress(body), "gzip", limit) == body
    assert content_encoding.inflate(zlib.compress(body), "deflate", limit) == body
    assert content_encoding.inflate(gzip.compress(body) * 2, "gzip", limit) == body * 2  # members past a chunk


def test_a_gzip_body_of_many_members_is_refused_before_it_costs_quadratic_time():
    empty = gzip.compress(b"")
    allowed = empty * (content_encoding.MAX_GZIP_MEMBERS - 1) + gzip.compress(b"frame")
    assert content_encoding.inflate(allowed, "gzip", 1 << 20) == b"frame"
    # each member used to start with a copy of all after it: 100k empty members took 3.4 s, a 32 MiB body ~15 min
    with pytest.raises(ServiceError, match="over 16 members; compress the body as one stream") as raised:
        content_encoding.inflate(empty * 100_000 + gzip.compress(b"frame"), "gzip", 32 << 20)
    assert raised.value.code is ErrorCode.BAD_REQUEST


def test_inflate_stops_one_byte_past_the_limit():
    body = b"x" * 5000
    assert content_encoding.inflate(gzip.compress(body), "gzip", 5000) == body
    with pytest.raises(ServiceError) as raised:
        content_encoding.inflate(gzip.compress(body), "gzip", 4999)
    assert raised.value.code is ErrorCode.BODY_TOO_LARGE


@pytest.mark.parametrize(
    "body, header, code",
    [
        (b"{}", "br", ErrorCode.UNSUPPORTED_MEDIA_TYPE),
        (b"not gzip", "gzip", ErrorCode.BAD_REQUEST),
        (zlib.compress(b"{}") + b"tail", "deflate", ErrorCode.BAD_REQUEST),
    ],
)
def test_inflate_refuses_what_it_cannot_undo(body, header, code):
    with pytest.raises(ServiceError) as raised:
        content_encoding.inflate(body, header, 10_000)
    assert raised.value.code is code
