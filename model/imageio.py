"""Decode untrusted image bytes into RGB uint8 safely, and encode results as PNG.

Decisions (documented here because every caller inherits them):
- Size limits are checked from the header, before any pixel is decoded. Pillow's own guard
  (``Image.MAX_IMAGE_PIXELS``, process-wide, left at Pillow's default of ~89 MP so other code is
  unaffected) is a backstop: its ``DecompressionBombError`` (headers over ~179 MP, raised while
  opening) becomes an ``ImageError`` too, and its warning band never reaches decoding because the
  caller's ``max_pixels`` is checked first.
- Transparency is composited over black: a transparent pixel carries no observation, and black is
  what the fisheye's dark border looks like, so FoV detection treats it as blind.
- 16-bit and 32-bit integer greyscale is scaled linearly from the full 16-bit range
  (``round(v * 255 / 65535)``), keeping photometry rather than stretching contrast; values outside
  0..65535 (``I``) and float images (``F``) not in [0, 1] are min-max stretched.
- Colour spaces other than RGB are converted with Pillow's own rules: CMYK (print/scan pipelines,
  some cameras; Adobe's inverted CMYK JPEGs are read as such) by the naive ink complement (an
  embedded ICC profile is not applied), CIELAB through LittleCMS (D50 LAB → sRGB), YCbCr and HSV
  by their standard formulas.
- Multi-frame files (GIF, APNG, TIFF) use their first frame. EXIF orientation is applied.
- A JPEG with more than ``MAX_JPEG_SCANS`` scans is refused before decoding (a progressive "scan bomb"
  costs a full pass over the image per ~36 bytes of file).
"""

from __future__ import annotations

import io
import re

import cv2
import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from model.errors import ImageError, ImageTooLargeError

MIN_SIDE = 16  # below this a fisheye frame carries no usable content
# libjpeg decodes a progressive JPEG's every block once per scan (~3 ms per scan at 4096², ~36 bytes of file
# each): libjpeg-turbo's documented guard is a scan limit, which Pillow does not set, so it is checked here.
MAX_JPEG_SCANS = 100
DEFAULT_PNG_COMPRESS_LEVEL = 1  # zlib level 0-9; with the RLE strategy higher levels gain little

_SUPPORTED_MODES = "RGB, RGBA, RGBX, L, LA, 1, P, PA, CMYK, LAB, YCbCr, HSV, I;16 (all byte orders), I, F"
_COLOUR_SPACES = ("CMYK", "LAB", "YCbCr", "HSV")  # opaque, three or four channels: Pillow converts them
_ERRORS_WHILE_DECODING = (OSError, SyntaxError, ValueError, EOFError, IndexError, TypeError, MemoryError)


def _megapixels(pixels: int) -> str:
    return f"{pixels / 1e6:.1f} MP" if pixels >= 100_000 else f"{pixels} px"


def _check_size(width: int, height: int, max_pixels: int, max_side: int | None, min_side: int) -> None:
    if width < min_side or height < min_side:
        raise ImageError(f"image is {width}×{height} px, too small: each side must be at least {min_side} px")
    too_wide = max_side is not None and max(width, height) > max_side
    if too_wide or width * height > max_pixels:
        limit = f"{max_side}×{max_side} ({_megapixels(max_pixels)})" if max_side else _megapixels(max_pixels)
        raise ImageTooLargeError(
            f"image is {width}×{height} px ({_megapixels(width * height)}), the limit is {limit}; "
            "downscale it before sending"
        )


def _composite_over_black(rgba: np.ndarray) -> np.ndarray:
    """uint8 [H, W, 4] → uint8 [H, W, 3], rgb * alpha / 255 rounded (alpha 255 keeps rgb exactly)."""
    rgb = rgba[..., :3].astype(np.uint16)
    alpha = rgba[..., 3:4].astype(np.uint16)
    return ((rgb * alpha + 127) // 255).astype(np.uint8)


def _scale_to_uint8(values: np.ndarray, *, integer_16bit: bool) -> np.ndarray:
    """Greyscale of any numeric dtype → uint8, see the module docstring for the rule."""
    values = np.nan_to_num(values.astype(np.float64, copy=False), nan=0.0, posinf=0.0, neginf=0.0)
    low, high = float(values.min()), float(values.max())
    if integer_16bit and low >= 0 and high <= 65535:
        scaled = values * (255.0 / 65535.0)
    elif not integer_16bit and low >= 0 and high <= 1:
        scaled = values * 255.0
    elif high > low:
        scaled = (values - low) * (255.0 / (high - low))
    else:
        scaled = np.zeros_like(values)
    return np.clip(np.rint(scaled), 0, 255).astype(np.uint8)


def rgb_array(image: Image.Image) -> np.ndarray:
    """Any supported PIL image → RGB uint8 [H, W, 3] (a fresh, contiguous array).

    Raises ``ImageError`` naming the mode for modes that have no faithful RGB reading.
    """
    mode = image.mode
    if mode == "RGB":
        return np.array(image, dtype=np.uint8)
    if mode in ("RGBX", "1", "L", *_COLOUR_SPACES):
        return np.array(image.convert("RGB"), dtype=np.uint8)
    if mode == "RGBA":
        return _composite_over_black(np.asarray(image))
    if mode in ("LA", "PA", "La", "RGBa"):
        return _composite_over_black(np.asarray(image.convert("RGBA")))
    if mode == "P":
        palette_alpha = image.palette is not None and image.palette.mode == "RGBA"
        if "transparency" in image.info or palette_alpha:
            return _composite_over_black(np.asarray(image.convert("RGBA")))
        return np.array(image.convert("RGB"), dtype=np.uint8)
    if mode.startswith("I;16") or mode == "I":
        grey = _scale_to_uint8(np.asarray(image), integer_16bit=True)
        return np.repeat(grey[..., None], 3, axis=2)
    if mode == "F":
        grey = _scale_to_uint8(np.asarray(image), integer_16bit=False)
        return np.repeat(grey[..., None], 3, axis=2)
    raise ImageError(f"image mode {mode!r} is not supported (supported: {_SUPPORTED_MODES}); convert it to RGB")


def to_rgb(image: Image.Image) -> Image.Image:
    """Any supported PIL image → a PIL image in mode RGB (identity for RGB images)."""
    if image.mode == "RGB":
        return image
    return Image.fromarray(rgb_array(image), mode="RGB")


def _bomb_error(exc: Exception, max_pixels: int | None) -> ImageTooLargeError:
    """Pillow's guard fired while reading the header; it reports the pixel count, not the sides."""
    claimed = re.search(r"\((\d+) pixels\)", str(exc))
    size = f"{_megapixels(int(claimed.group(1)))} " if claimed else ""
    limit = f", the limit is {_megapixels(max_pixels)}" if max_pixels else ""
    return ImageTooLargeError(f"image header claims {size}(a decompression bomb){limit}; refused before decoding")


def _check_jpeg_scans(data: bytes) -> None:
    """Refuse a JPEG with more scans than any encoder writes, before libjpeg walks every block once per scan."""
    # Entropy-coded data stuffs every 0xFF with 0x00, so FF DA is an SOS marker (or inside an APP segment,
    # e.g. an EXIF thumbnail's own): the count is an upper bound on the scans, at C speed.
    scans = data.count(b"\xff\xda")
    if scans > MAX_JPEG_SCANS:
        raise ImageError(
            f"JPEG has {scans} scans; at most {MAX_JPEG_SCANS} are decoded (encoders write 1-20, progressive "
            "ones ~10): re-encode it as baseline or standard progressive"
        )


def _open_lazily(data: bytes, max_pixels: int | None) -> Image.Image:
    if not data:
        raise ImageError("image is empty (0 bytes); send the file's contents")
    try:
        image = Image.open(io.BytesIO(data))  # reads the header only
    except UnidentifiedImageError:
        raise ImageError(
            f"data is not a recognised image ({len(data)} bytes); send a PNG, JPEG, WebP, BMP or TIFF file"
        ) from None
    except Image.DecompressionBombError as exc:
        raise _bomb_error(exc, max_pixels) from None
    except _ERRORS_WHILE_DECODING as exc:
        _refuse_metadata_bomb(exc)
        raise ImageError(f"image header is corrupt: {exc}") from None
    if image.format == "JPEG":
        _check_jpeg_scans(data)
    return image


def _refuse_metadata_bomb(exc: Exception) -> None:
    """A valid PNG whose text or ICC chunks pass Pillow's bound is refused as that, not as a corrupt image."""
    if "MAX_TEXT_CHUNK" in str(exc) or "MAX_TEXT_MEMORY" in str(exc):
        raise ImageError(
            "the PNG's metadata (text or ICC chunks) inflates past the decoder's safety limit; strip the "
            "metadata (re-save the image without it) and send it again"
        ) from None


def _load_pixels(image: Image.Image) -> None:
    try:
        image.load()
    except Image.DecompressionBombError as exc:
        raise _bomb_error(exc, None) from None
    except _ERRORS_WHILE_DECODING as exc:
        _refuse_metadata_bomb(exc)
        raise ImageError(
            f"image data is truncated or corrupt ({image.format or 'unknown format'} "
            f"{image.width}×{image.height}): {exc}"
        ) from None


def _apply_exif_orientation(image: Image.Image) -> Image.Image:
    try:
        return ImageOps.exif_transpose(image) or image
    except (*_ERRORS_WHILE_DECODING, KeyError):
        return image  # a malformed EXIF block is not worth refusing the photo for


def decode_image(data: bytes, max_pixels: int, max_side: int | None = None, *, min_side: int = MIN_SIDE) -> Image.Image:
    """Decode untrusted bytes into an RGB PIL image, refusing anything unusable with ``ImageError``.

    The width/height limits (``max_pixels`` in total, ``max_side`` per side, ``min_side``) are
    checked from the header before the pixels are decoded. EXIF orientation is applied, and the
    result is always mode RGB (see the module docstring for how other modes are converted).
    """
    image = _open_lazily(bytes(data) if not isinstance(data, bytes) else data, max_pixels)
    _check_size(image.width, image.height, max_pixels, max_side, min_side)
    _load_pixels(image)
    image = _apply_exif_orientation(image)
    return to_rgb(image)


def encode_png(array: np.ndarray, compress_level: int = DEFAULT_PNG_COMPRESS_LEVEL) -> bytes:
    """Encode uint8 [H, W] (grey / label map), [H, W, 3] (RGB) or [H, W, 4] (RGBA) as PNG bytes.

    OpenCV's encoder with zlib's run-length strategy: on this project's outputs (photos, label
    maps, palette renderings) it is faster than Pillow's and gives files up to 2× smaller.
    """
    array = np.asarray(array)
    if array.dtype != np.uint8:
        raise ValueError(f"encode_png needs uint8, got {array.dtype}")
    if array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] not in (3, 4)):
        raise ValueError(f"encode_png needs [H, W], [H, W, 3] or [H, W, 4], got shape {array.shape}")
    if array.ndim == 3:
        array = cv2.cvtColor(array, cv2.COLOR_RGB2BGR if array.shape[2] == 3 else cv2.COLOR_RGBA2BGRA)
    params = [cv2.IMWRITE_PNG_COMPRESSION, compress_level, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    ok, encoded = cv2.imencode(".png", np.ascontiguousarray(array), params)
    if not ok:
        raise ValueError(f"PNG encoding failed for an array of shape {array.shape}")
    return encoded.tobytes()


def decode_label_png(data: bytes, max_pixels: int | None = None) -> np.ndarray:
    """Decode a ground-truth label map (single channel, values are labels) → uint8 [H, W].

    Mode P files give their palette indices (the labels), not the palette colours.
    """
    image = _open_lazily(data, max_pixels)
    if image.format == "JPEG":  # lossy: its labels are off at every class edge, which no metric should score
        raise ImageError("label map is a JPEG, whose compression changes labels at every edge; send it as a PNG")
    if max_pixels is not None:
        _check_size(image.width, image.height, max_pixels, None, 1)
    _load_pixels(image)
    if image.mode in ("L", "P"):
        return np.array(image, dtype=np.uint8)
    if image.mode.startswith("I;16") or image.mode == "I":
        values = np.asarray(image)
        if values.size and (values.min() < 0 or values.max() > 255):
            raise ImageError(f"label map has values {int(values.min())}..{int(values.max())}; labels must be 0..255")
        return values.astype(np.uint8)
    raise ImageError(
        f"label map must be a single-channel PNG (mode L or P), got mode {image.mode!r}; "
        "is this a colour rendering rather than a labelIds/labelTrainIds map?"
    )
