"""HDR cubemaps in KTX 1 files (Filament's ``cmgen`` skyboxes, as Open3D ships them) → equirectangular panoramas.

Only what those files use is read: KTX 1.1, little-endian, one array layer, six faces, uncompressed
``GL_R11F_G11F_B10F`` texels (three unsigned small floats packed in 32 bits); the first mip level is
taken. Faces follow the OpenGL cubemap convention (+X, −X, +Y, −Y, +Z, −Z, each seen from the centre
with t running down), which the panorama's world frame maps onto as x right, y up, z forward; the
result joins the faces without seams (``tests/test_cubemap.py`` checks a generated cube).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import cv2
import numpy as np

from model.data import DatasetError

KTX1_MAGIC = b"\xabKTX 11\xbb\r\n\x1a\n"
GL_R11F_G11F_B10F = 0x8C3A
ENDIAN_REFERENCE = 0x04030201
FACES = 6
REMAP_COLUMNS = 4096  # cv2.remap takes maps below 32767 px a side: sample in rows of this many


def _small_float(bits: np.ndarray, mantissa_bits: int) -> np.ndarray:
    """Unsigned 11- or 10-bit floats (5-bit exponent, bias 15) → float32; Inf/NaN codes read as 0."""
    exponent = ((bits >> mantissa_bits) & 31).astype(np.float64)
    mantissa = (bits & ((1 << mantissa_bits) - 1)).astype(np.float64) / (1 << mantissa_bits)
    normal = (1.0 + mantissa) * np.exp2(exponent - 15.0)
    value = np.where(exponent == 0, mantissa * 2.0**-14, normal)
    return np.where(exponent == 31, 0.0, value).astype(np.float32)


def decode_r11g11b10(texels: np.ndarray) -> np.ndarray:
    """uint32 packed texels [..] → linear RGB float32 [.., 3] (R in bits 0–10, G 11–21, B 22–31)."""
    texels = texels.astype(np.uint32)
    return np.stack(
        [_small_float(texels & 0x7FF, 6), _small_float((texels >> 11) & 0x7FF, 6), _small_float(texels >> 22, 5)],
        axis=-1,
    )


def read_ktx_cubemap(path: Path) -> np.ndarray:
    """A KTX 1 R11F_G11F_B10F cubemap's first mip level → float32 [6, n, n, 3] in +X, −X, +Y, −Y, +Z, −Z order."""
    data = Path(path).read_bytes()
    if data[:12] != KTX1_MAGIC or len(data) < 68:
        raise DatasetError(f"{path} is not a KTX 1 file")
    header = struct.unpack("<13I", data[12:64])
    endian, gl_type, _, _, internal_format, _, width, height, depth, layers, faces, _, kv_bytes = header
    if endian != ENDIAN_REFERENCE or internal_format != GL_R11F_G11F_B10F or gl_type != GL_R11F_G11F_B10F:
        raise DatasetError(f"{path}: only little-endian GL_R11F_G11F_B10F KTX files are read")
    if faces != FACES or width != height or depth or layers:
        raise DatasetError(f"{path} is not a square cubemap ({faces} faces, {width}×{height})")
    offset = 64 + kv_bytes
    (face_bytes,) = struct.unpack("<I", data[offset : offset + 4])
    if face_bytes != width * height * 4 or offset + 4 + FACES * face_bytes > len(data):
        raise DatasetError(f"{path}: truncated or padded faces ({face_bytes} bytes each, {width}² texels)")
    texels = np.frombuffer(data, dtype="<u4", count=FACES * width * height, offset=offset + 4)
    return decode_r11g11b10(texels.reshape(FACES, height, width))


def _face_coordinates(face: int, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenGL's (s_c, t_c) for directions whose major axis is ``face``'s (world x right, y up, z forward)."""
    return {
        0: (-z, -y), 1: (z, -y),  # +X, −X
        2: (x, z), 3: (x, -z),  # +Y, −Y
        4: (x, -y), 5: (-x, -y),  # +Z, −Z
    }[face]  # fmt: skip


def cubemap_to_equirect(faces: np.ndarray, width: int | None = None) -> np.ndarray:
    """float [6, n, n, 3] cubemap → float32 [width / 2, width, 3] equirectangular (default width 4n).

    Longitude 0 is +Z at the centre column and grows towards +X, latitude grows up (+Y), the
    orientation ``model.data.panorama`` renders from.
    """
    n = faces.shape[1]
    width = width or 4 * n
    height = width // 2
    longitude = ((np.arange(width) + 0.5) / width - 0.5) * 2.0 * math.pi
    latitude = (0.5 - (np.arange(height) + 0.5) / height) * math.pi
    longitude, latitude = np.meshgrid(longitude, latitude)
    x = np.cos(latitude) * np.sin(longitude)
    y = np.sin(latitude)
    z = np.cos(latitude) * np.cos(longitude)
    axes = np.stack([x, y, z])
    major = np.abs(axes).argmax(axis=0)
    out = np.zeros((height, width, 3), np.float32)
    for face in range(FACES):
        axis, sign = divmod(face, 2)
        selected = (major == axis) & ((axes[axis] > 0) == (sign == 0))
        if not selected.any():
            continue
        scale = np.abs(axes[axis][selected])
        s_c, t_c = _face_coordinates(face, x[selected], y[selected], z[selected])
        out[selected] = _sample(faces[face], (s_c / scale + 1.0) / 2.0 * n - 0.5, (t_c / scale + 1.0) / 2.0 * n - 0.5)
    return out


def _sample(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image`` at pixel coordinates (u, v) [k] → [k, 3] (edges replicate)."""
    count = u.size
    pad = -count % REMAP_COLUMNS
    map_u = np.pad(u, (0, pad)).reshape(-1, REMAP_COLUMNS).astype(np.float32)
    map_v = np.pad(v, (0, pad)).reshape(-1, REMAP_COLUMNS).astype(np.float32)
    sampled = cv2.remap(image.astype(np.float32), map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return sampled.reshape(-1, 3)[:count]
