"""Decoding untrusted image bytes: modes, EXIF orientation, limits, bombs, truncation; PNG encoding."""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from model.errors import ImageError
from model.imageio import decode_image, decode_label_png, encode_png, rgb_array
from tests.fisheye_frames import encoded, random_rgb

LIMIT = 4096 * 4096


def decode(data: bytes) -> np.ndarray:
    image = decode_image(data, max_pixels=LIMIT)
    assert image.mode == "RGB"
    return np.asarray(image)


def png_header_only(width: int, height: int, bit_depth: int = 8, colour_type: int = 2) -> bytes:
    """A PNG whose IHDR claims width×height but that carries no pixel data (a bomb's header)."""

    def chunk(kind: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))

    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b"")


# --- modes -----------------------------------------------------------------------------------------


def test_rgb_png_is_returned_exactly():
    rgb = random_rgb(37, 23)
    assert np.array_equal(decode(encoded(Image.fromarray(rgb))), rgb)


def test_rgba_is_composited_over_black():
    rgb = random_rgb(20, 18)
    alpha = np.zeros((18, 20), dtype=np.uint8)
    alpha[:, :10] = 255
    alpha[:, 10:15] = 128
    out = decode(encoded(Image.fromarray(np.dstack([rgb, alpha]), mode="RGBA")))
    assert np.array_equal(out[:, :10], rgb[:, :10])  # opaque: unchanged
    assert np.array_equal(out[:, 15:], np.zeros_like(rgb[:, 15:]))  # transparent: black (blind)
    half = np.rint(rgb[:, 10:15].astype(np.float64) * 128 / 255).astype(np.uint8)
    assert np.abs(out[:, 10:15].astype(int) - half).max() <= 1


def test_greyscale_l_and_la_become_grey_rgb():
    grey = random_rgb(19, 17)[..., 0]
    out = decode(encoded(Image.fromarray(grey, mode="L")))
    assert np.array_equal(out, np.repeat(grey[..., None], 3, axis=2))
    la = Image.fromarray(np.dstack([grey, np.full_like(grey, 255)]), mode="LA")
    assert np.array_equal(decode(encoded(la)), out)


def test_palette_image_uses_its_colours_and_transparency():
    palette_image = Image.fromarray(random_rgb(24, 16)).quantize(colors=16)
    expected = np.asarray(palette_image.convert("RGB"))
    assert np.array_equal(decode(encoded(palette_image)), expected)

    indices = np.asarray(palette_image).copy()
    transparent_index = int(indices[0, 0])
    out = decode(encoded(palette_image, transparency=transparent_index))
    assert np.array_equal(out[indices == transparent_index], np.zeros((int((indices == transparent_index).sum()), 3)))


def test_bilevel_image_is_black_and_white():
    bits = (random_rgb(16, 16)[..., 0] > 127).astype(np.uint8) * 255
    out = decode(encoded(Image.fromarray(bits, mode="L").convert("1")))
    assert set(np.unique(out)) <= {0, 255}
    assert np.array_equal(out[..., 0], bits)


@pytest.mark.parametrize("fmt", ["PNG", "TIFF"])
def test_16bit_greyscale_scales_full_range_to_8bit(fmt):
    values = (np.arange(256, dtype=np.uint16).reshape(16, 16) * 257).astype(np.uint16)  # k·257 ↔ k
    image = Image.fromarray(values)
    assert image.mode == "I;16"
    out = decode(encoded(image, fmt))
    assert np.array_equal(out[..., 0], np.arange(256, dtype=np.uint8).reshape(16, 16))
    assert np.array_equal(out[..., 0], out[..., 2])


def test_big_endian_16bit_and_32bit_integer_modes():
    values = np.arange(256, dtype=np.uint16).reshape(16, 16) * 257
    big_endian = Image.frombytes("I;16B", (16, 16), values.astype(">u2").tobytes())
    assert np.array_equal(rgb_array(big_endian)[..., 1], np.arange(256, dtype=np.uint8).reshape(16, 16))
    as_int32 = Image.fromarray(values.astype(np.int32), mode="I")
    out = decode(encoded(as_int32, "TIFF"))
    assert np.array_equal(out[..., 0], np.arange(256, dtype=np.uint8).reshape(16, 16))


def test_float_image_in_unit_range_scales_by_255():
    values = np.linspace(0.0, 1.0, 256, dtype=np.float32).reshape(16, 16)
    out = decode(encoded(Image.fromarray(values, mode="F"), "TIFF"))
    assert np.array_equal(out[..., 0], np.rint(values * 255).astype(np.uint8))


def smooth_rgb(width: int = 64, height: int = 48) -> np.ndarray:
    """A gradient photo stand-in: lossy and 8-bit colour-space round trips stay within a few levels."""
    yy, xx = np.mgrid[0:height, 0:width]
    return np.dstack([xx * 255 // width, yy * 255 // height, 200 - xx * 120 // width]).astype(np.uint8)


def test_cmyk_jpeg_is_converted_to_rgb():
    rgb = smooth_rgb()
    cmyk_jpeg = encoded(Image.fromarray(rgb).convert("CMYK"), "JPEG", quality=95)
    assert Image.open(io.BytesIO(cmyk_jpeg)).mode == "CMYK"  # a real four-channel (Adobe) JPEG
    out = decode(cmyk_jpeg)
    assert out.shape == rgb.shape
    assert np.abs(out.astype(int) - rgb).mean() < 3


def test_cmyk_ink_is_complemented_exactly():
    cmyk = np.zeros((16, 16, 4), dtype=np.uint8)
    cmyk[:8, :, 0] = 255  # full cyan → no red
    cmyk[8:, :, 3] = 255  # full black
    out = decode(encoded(Image.fromarray(cmyk, mode="CMYK"), "TIFF"))
    assert (out[:8] == [0, 255, 255]).all() and (out[8:] == 0).all()


def test_lab_tiff_is_converted_to_rgb():
    from PIL import ImageCms

    rgb = smooth_rgb()
    to_lab = ImageCms.buildTransform(ImageCms.createProfile("sRGB"), ImageCms.createProfile("LAB"), "RGB", "LAB")
    lab_tiff = encoded(ImageCms.applyTransform(Image.fromarray(rgb), to_lab), "TIFF")
    assert Image.open(io.BytesIO(lab_tiff)).mode == "LAB"
    out = decode(lab_tiff)
    assert np.abs(out.astype(int) - rgb).mean() < 3
    assert np.corrcoef(out.reshape(-1), rgb.reshape(-1))[0, 1] > 0.99


@pytest.mark.parametrize("mode", ["YCbCr", "HSV"])
def test_ycbcr_and_hsv_images_are_converted_to_rgb(mode):
    rgb = smooth_rgb()
    converted = Image.fromarray(rgb).convert(mode)
    data = encoded(converted, "TIFF") if mode == "YCbCr" else None
    if data is not None:
        assert Image.open(io.BytesIO(data)).mode == "YCbCr"
        out = decode(data)
    else:  # no file format stores HSV: the in-memory image goes through the same conversion
        out = rgb_array(converted)
    assert np.abs(out.astype(int) - rgb).max() <= 8


# --- EXIF orientation ------------------------------------------------------------------------------


def test_exif_orientation_6_jpeg_is_rotated_upright():
    # A wide frame with a red block in its top-left corner, stored with "rotate 90° CW to display".
    stored = np.full((24, 40, 3), 40, dtype=np.uint8)
    stored[:8, :8] = (255, 0, 0)
    exif = Image.Exif()
    exif[0x0112] = 6
    data = encoded(Image.fromarray(stored), "JPEG", exif=exif.tobytes(), quality=95)
    out = decode(data)
    assert out.shape == (40, 24, 3)  # width and height swapped
    assert out[:8, -8:, 0].mean() > 200 and out[:8, -8:, 1].mean() < 60  # red now top-right
    assert out[:8, :8, 0].mean() < 80


def test_jpeg_without_orientation_keeps_geometry():
    data = encoded(Image.fromarray(random_rgb(40, 24)), "JPEG")
    assert decode(data).shape == (24, 40, 3)


# --- refusals --------------------------------------------------------------------------------------


def test_empty_data_is_refused():
    with pytest.raises(ImageError, match="empty"):
        decode(b"")


def test_not_an_image_is_refused():
    with pytest.raises(ImageError, match="not a recognised image"):
        decode(b"GIF-ish nonsense" * 10)


def test_truncated_png_is_refused():
    data = encoded(Image.fromarray(random_rgb(64, 64)))
    with pytest.raises(ImageError, match="truncated or corrupt"):
        decode(data[: len(data) // 2])


def test_tiny_image_is_refused():
    with pytest.raises(ImageError, match=r"9×30 px, too small.*16 px"):
        decode(encoded(Image.fromarray(random_rgb(9, 30))))


def test_header_claiming_9000x9000_is_refused_before_decoding():
    bomb = png_header_only(9000, 9000)  # no pixel data at all: decoding would fail, so refusal came first
    with pytest.raises(ImageError, match=r"9000×9000 px \(81\.0 MP\), the limit is 4096×4096 \(16\.8 MP\)"):
        decode_image(bomb, max_pixels=LIMIT, max_side=4096)
    with pytest.raises(ImageError, match=r"9000×9000 px \(81\.0 MP\), the limit is 16\.8 MP"):
        decode_image(bomb, max_pixels=LIMIT)


@pytest.mark.parametrize("max_pixels", [LIMIT, 10**12])
def test_header_claiming_50000x50000_hits_the_bomb_guard(max_pixels):
    # Pillow's own guard fires while opening (2.5 GP); it still becomes a one-line ImageError.
    with pytest.raises(ImageError, match=r"claims 2500\.0 MP \(a decompression bomb\)"):
        decode_image(png_header_only(50000, 50000), max_pixels=max_pixels)


def test_highly_compressible_huge_png_is_refused_by_its_size():
    data = encoded(Image.new("L", (4200, 4200)), compress_level=9)
    assert len(data) < 100_000  # tiny on the wire, 17.6 MP decoded
    with pytest.raises(ImageError, match=r"4200×4200 px \(17\.6 MP\), the limit is 4096×4096 \(16\.8 MP\)"):
        decode_image(data, max_pixels=LIMIT, max_side=4096)


def test_side_limit_alone_refuses_a_long_thin_image():
    data = encoded(Image.new("RGB", (5000, 16)))
    with pytest.raises(ImageError, match="5000×16"):
        decode_image(data, max_pixels=LIMIT, max_side=4096)


# --- encoding and label maps -----------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(21, 13), (21, 13, 3), (21, 13, 4)])
def test_encode_png_round_trips(shape):
    array = np.random.default_rng(3).integers(0, 256, shape, dtype=np.uint8)
    for level in (1, 3):
        assert np.array_equal(np.asarray(Image.open(io.BytesIO(encode_png(array, level)))), array)


def test_encode_png_refuses_wrong_dtype_and_shape():
    with pytest.raises(ValueError, match="uint8"):
        encode_png(np.zeros((4, 4), dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        encode_png(np.zeros((4, 4, 2), dtype=np.uint8))


def test_label_png_keeps_values_of_l_and_indices_of_p():
    labels = np.random.default_rng(4).integers(0, 19, (17, 23)).astype(np.uint8)
    labels[0, :5] = 255
    assert np.array_equal(decode_label_png(encode_png(labels)), labels)
    paletted = Image.fromarray(labels, mode="L").convert("P")
    paletted.putpalette([(i * 7) % 256 for i in range(768)])
    assert np.array_equal(decode_label_png(encoded(paletted)), labels)


def test_label_png_refuses_colour_renderings_and_out_of_range_values():
    with pytest.raises(ImageError, match=r"single-channel.*colour rendering"):
        decode_label_png(encode_png(random_rgb(16, 16)))
    wide = Image.fromarray(np.full((16, 16), 300, dtype=np.uint16))
    with pytest.raises(ImageError, match=r"labels must be 0\.\.255"):
        decode_label_png(encoded(wide))
    with pytest.raises(ImageError, match="truncated or corrupt"):
        data = encode_png(np.random.default_rng(5).integers(0, 19, (64, 64)).astype(np.uint8))
        decode_label_png(data[: len(data) // 2])


def test_a_png_whose_metadata_passes_the_decoder_bound_is_refused_as_that_not_as_corrupt():
    from PIL import PngImagePlugin

    early = io.BytesIO()
    info = PngImagePlugin.PngInfo()
    info.add_text("comment", "x" * 2_000_000, zip=True)  # a zTXt chunk before the pixels: read with the header
    Image.new("RGB", (64, 64)).save(early, format="PNG", pnginfo=info)
    plain = io.BytesIO()
    Image.new("RGB", (64, 64)).save(plain, format="PNG")
    payload = b"comment\x00\x00" + zlib.compress(b"x" * 3_000_000)  # one after the pixels: read by load()
    chunk = struct.pack(">I", len(payload)) + b"zTXt" + payload + struct.pack(">I", zlib.crc32(b"zTXt" + payload))
    iend = plain.getvalue().rindex(b"IEND") - 4
    late = plain.getvalue()[:iend] + chunk + plain.getvalue()[iend:]
    for data in (early.getvalue(), late):
        with pytest.raises(ImageError, match="metadata .* strip the metadata") as refused:
            decode_image(data, 10**7)
        assert "corrupt" not in str(refused.value) and "MAX_TEXT" not in str(refused.value)
