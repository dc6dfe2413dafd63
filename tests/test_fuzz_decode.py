"""Fuzzing the decode/validate path with hypothesis: hostile bytes and FoV parameters meet only
``model.errors`` exceptions (what the service turns into 4xx / INVALID_ARGUMENT), never a crash.

Bounded: a fixed example budget per property and a per-example deadline (a slow decode of a
small input would be a denial-of-service bug, so the deadline is part of the check). Seeded via
``derandomize`` so CI runs the same examples every time.
"""

from __future__ import annotations

import io
import math
import struct
import zlib
from datetime import timedelta

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from model.errors import FishDreamerError, FovError, ImageError
from model.fov import validate_fov_circle
from model.frame import FovCircle, PreparedFrame
from model.imageio import MIN_SIDE, decode_image, decode_label_png
from model.preprocess import prepare_array
from tests.fisheye_frames import fisheye_frame

MAX_PIXELS = 256 * 256
MODEL_SIZE = 64
FUZZ = settings(
    max_examples=300,
    deadline=timedelta(seconds=10),  # generous for a shared 2-core machine; a decode bomb would take far longer
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _encode(image: Image.Image, fmt: str, **params: object) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format=fmt, **params)
    return buffer.getvalue()


def _seed_images() -> list[bytes]:
    """Small valid files of every format and mode the decoder reads: the starting points for mutation."""
    rgb = fisheye_frame(40, 32, 20, 16, 14, seed=1)
    image = Image.fromarray(rgb)
    grey = Image.fromarray(rgb[..., 0])
    rgba = Image.fromarray(np.dstack([rgb, rgb[..., 1]]), mode="RGBA")
    sixteen = Image.fromarray(rgb[..., 0].astype(np.uint16) * 257)  # mode I;16
    return [
        _encode(image, "PNG"),
        _encode(rgba, "PNG"),
        _encode(grey, "PNG"),
        _encode(image.convert("P"), "PNG"),
        _encode(sixteen, "PNG"),
        _encode(image, "JPEG", quality=80),
        _encode(image, "JPEG", quality=80, progressive=True),
        _encode(image, "BMP"),
        _encode(image, "GIF"),
        _encode(image, "TIFF"),
        _encode(image, "TIFF", compression="tiff_lzw"),
        _encode(image, "WEBP", quality=80),
    ]


SEEDS = _seed_images()


def _png_chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def _png_claiming(width: int, height: int, bit_depth: int, colour_type: int, idat: bytes) -> bytes:
    """A PNG with a valid IHDR (correct CRC) claiming any size, followed by arbitrary IDAT data."""
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", idat) + _png_chunk(b"IEND", b"")


def _check_decoded(image: Image.Image) -> None:
    """What a successful decode promises its callers."""
    assert image.mode == "RGB"
    assert image.width >= MIN_SIDE and image.height >= MIN_SIDE
    assert image.width * image.height <= MAX_PIXELS
    rgb = np.asarray(image)
    assert rgb.shape == (image.height, image.width, 3) and rgb.dtype == np.uint8


def _decode_or_image_error(data: bytes) -> Image.Image | None:
    try:
        image = decode_image(data, MAX_PIXELS)
    except ImageError as exc:
        assert str(exc), "an ImageError must say what is wrong"
        return None
    _check_decoded(image)
    return image


@st.composite
def mutated_image(draw: st.DrawFn) -> bytes:
    """A valid seed file, truncated, with bytes flipped, inserted or deleted."""
    data = bytearray(draw(st.sampled_from(SEEDS)))
    for _ in range(draw(st.integers(0, 8))):
        operation = draw(st.sampled_from(["flip", "insert", "delete", "truncate", "overwrite"]))
        if not data:
            break
        position = draw(st.integers(0, len(data) - 1))
        if operation == "flip":
            data[position] ^= draw(st.integers(1, 255))
        elif operation == "insert":
            data[position:position] = draw(st.binary(min_size=1, max_size=64))
        elif operation == "delete":
            del data[position : position + draw(st.integers(1, 64))]
        elif operation == "truncate":
            del data[position:]
        else:  # header fields (sizes, modes, offsets) sit in the first bytes; hit them often
            position = draw(st.integers(0, min(len(data), 64) - 1))
            data[position : position + 4] = draw(st.binary(min_size=4, max_size=4))
    return bytes(data)


@FUZZ
@given(st.binary(max_size=2048))
def test_random_bytes_are_refused_with_image_error(data: bytes) -> None:
    _decode_or_image_error(data)


@FUZZ
@given(mutated_image())
def test_mutated_images_decode_or_raise_image_error(data: bytes) -> None:
    _decode_or_image_error(data)


@FUZZ
@given(mutated_image())
def test_mutated_label_maps_decode_or_raise_image_error(data: bytes) -> None:
    try:
        labels = decode_label_png(data, MAX_PIXELS)
    except ImageError:
        return
    assert labels.dtype == np.uint8 and labels.ndim == 2 and labels.size <= MAX_PIXELS


@FUZZ
@given(
    width=st.integers(1, 2**31 - 1),
    height=st.integers(1, 2**31 - 1),
    depth_and_type=st.sampled_from([(8, 2), (8, 6), (8, 0), (16, 0), (16, 2), (1, 0), (8, 3), (8, 4)]),
    idat=st.binary(max_size=256),
)
def test_any_claimed_png_size_is_checked_before_pixels_are_decoded(
    width: int, height: int, depth_and_type: tuple[int, int], idat: bytes
) -> None:
    data = _png_claiming(width, height, *depth_and_type, idat or zlib.compress(b"\x00" * 64))
    image = _decode_or_image_error(data)
    oversized = width * height > MAX_PIXELS
    if oversized or min(width, height) < MIN_SIDE:
        assert image is None  # refused from the header: a 2^31-wide claim never reaches the decoder


@FUZZ
@given(
    cx=st.floats(allow_nan=True, allow_infinity=True, width=64),
    cy=st.floats(allow_nan=True, allow_infinity=True, width=64),
    r=st.floats(allow_nan=True, allow_infinity=True, width=64),
    width=st.integers(1, 20_000),
    height=st.integers(1, 20_000),
)
def test_fov_circle_validation_raises_only_fov_error(cx: float, cy: float, r: float, width: int, height: int) -> None:
    circle = FovCircle(cx, cy, r)
    try:
        checked = validate_fov_circle(circle, width, height)
    except FovError as exc:
        assert str(exc)
        return
    assert checked == circle
    assert all(math.isfinite(v) for v in (cx, cy, r)) and 0 < r <= max(width, height)


def _circle_strategy(width: int, height: int) -> st.SearchStrategy[FovCircle | None]:
    """None (detect), a plausible circle, or anything at all."""
    near = st.builds(
        FovCircle,
        st.floats(-width, 2 * width, allow_nan=False),
        st.floats(-height, 2 * height, allow_nan=False),
        st.floats(0.1, 2 * max(width, height), allow_nan=False),
    )
    wild = st.builds(FovCircle, st.floats(), st.floats(), st.floats())
    return st.one_of(st.none(), near, wild)


@st.composite
def frame_and_circle(draw: st.DrawFn) -> tuple[np.ndarray, FovCircle | None]:
    width, height = draw(st.integers(MIN_SIDE, 160)), draw(st.integers(MIN_SIDE, 160))
    kind = draw(st.sampled_from(["fisheye", "noise", "flat"]))
    seed = draw(st.integers(0, 2**16))
    if kind == "fisheye":
        r = draw(st.floats(2, max(width, height)))
        rgb = fisheye_frame(width, height, draw(st.floats(0, width)), draw(st.floats(0, height)), r, seed=seed)
    elif kind == "noise":
        rgb = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    else:
        rgb = np.full((height, width, 3), draw(st.integers(0, 255)), dtype=np.uint8)
    return rgb, draw(_circle_strategy(width, height))


@FUZZ
@given(frame_and_circle())
def test_preprocess_gives_a_valid_canvas_or_a_model_error(case: tuple[np.ndarray, FovCircle | None]) -> None:
    rgb, circle = case
    try:
        prepared = prepare_array(rgb, MODEL_SIZE, circle)
    except FishDreamerError as exc:
        assert isinstance(exc, FovError | ImageError) and str(exc)
        return
    assert isinstance(prepared, PreparedFrame)
    model_input = prepared.model_input
    assert model_input.shape == (3, MODEL_SIZE, MODEL_SIZE) and model_input.dtype == np.float32
    assert np.isfinite(model_input).all() and model_input.min() >= 0 and model_input.max() <= 1
    assert prepared.blind_mask.shape == (MODEL_SIZE, MODEL_SIZE) and set(np.unique(prepared.blind_mask)) <= {0, 1}
    assert (model_input[:, prepared.blind_mask == 1] == 0).all()  # the blind area carries no input
    used = prepared.geometry.fov_circle
    validate_fov_circle(used, rgb.shape[1], rgb.shape[0])  # whatever circle was used is a valid one


@pytest.mark.parametrize("seed_index", range(len(SEEDS)))
def test_every_seed_image_decodes(seed_index: int) -> None:
    # The mutation fuzzing above only means something if its starting points are valid images.
    assert _decode_or_image_error(SEEDS[seed_index]) is not None
