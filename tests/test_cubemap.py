"""KTX cubemaps → equirectangular panoramas, and the skybox calibration set rendered from them."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest
from PIL import Image

from model.data import DatasetError
from model.data.cubemap import GL_R11F_G11F_B10F, KTX1_MAGIC, cubemap_to_equirect, decode_r11g11b10, read_ktx_cubemap
from model.data.open3d_skies import EXCLUDED, build_skybox_set


def _pack(r_exp: int, r_man: int, g_exp: int, g_man: int, b_exp: int, b_man: int) -> int:
    return (r_exp << 6 | r_man) | (g_exp << 6 | g_man) << 11 | (b_exp << 5 | b_man) << 22


def test_r11g11b10_texels_decode_to_the_floats_their_bits_spell():
    texels = np.array([
        _pack(15, 0, 14, 0, 16, 0),  # 1.0, 0.5, 2.0
        _pack(15, 32, 0, 32, 0, 0),  # 1.5, a denormal 0.5·2⁻¹⁴, 0
        _pack(31, 0, 30, 63, 1, 31),  # Inf reads 0, the largest 11-bit float, the smallest normal with a mantissa
    ], dtype=np.uint32)  # fmt: skip
    decoded = decode_r11g11b10(texels)
    assert decoded[0].tolist() == [1.0, 0.5, 2.0]
    assert decoded[1].tolist() == pytest.approx([1.5, 0.5 * 2.0**-14, 0.0])
    assert decoded[2].tolist() == pytest.approx([0.0, (1 + 63 / 64) * 2.0**15, (1 + 31 / 32) * 2.0**-14])


def _direction(face: int, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The OpenGL specification's face table read backwards: (s, t) in [0, 1] on ``face`` → world direction."""
    sc, tc = 2.0 * s - 1.0, 2.0 * t - 1.0
    one = np.ones_like(sc)
    x, y, z = {
        0: (one, -tc, -sc), 1: (-one, -tc, sc), 2: (sc, one, tc),
        3: (sc, -one, -tc), 4: (sc, -tc, one), 5: (-sc, -tc, -one),
    }[face]  # fmt: skip
    d = np.stack([x, y, z], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _colour(direction: np.ndarray) -> np.ndarray:
    """A smooth, direction-unique test colour: each channel one world axis."""
    return ((direction + 1.0) / 2.0).astype(np.float32)


def _cube(n: int) -> np.ndarray:
    centres = (np.arange(n) + 0.5) / n
    s, t = np.meshgrid(centres, centres)  # rows are t, running down the face
    return np.stack([_colour(_direction(face, s, t)) for face in range(6)])


def test_a_cube_of_known_directions_unfolds_into_the_panorama_of_the_same_directions_without_seams():
    panorama = cubemap_to_equirect(_cube(64), width=256)
    assert panorama.shape == (128, 256, 3)
    longitude = ((np.arange(256) + 0.5) / 256 - 0.5) * 2 * math.pi
    latitude = (0.5 - (np.arange(128) + 0.5) / 128) * math.pi
    longitude, latitude = np.meshgrid(longitude, latitude)
    # longitude 0 looks along +z, +90° along +x; latitude up is +y
    truth = _colour(np.stack(
        [np.cos(latitude) * np.sin(longitude), np.sin(latitude), np.cos(latitude) * np.cos(longitude)], axis=-1
    ))  # fmt: skip
    error = np.abs(panorama - truth)
    assert float(error.max()) < 0.01  # bilinear sampling of 64² faces errs by 0.003; a swapped or mirrored face ≥ 0.7


def _ktx(faces: np.ndarray, internal_format: int = GL_R11F_G11F_B10F) -> bytes:
    """A KTX 1 cubemap of uint32 texels [6, n, n], one mip level, no key/value data."""
    n = faces.shape[1]
    header = struct.pack(
        "<13I", 0x04030201, internal_format, 1, internal_format, internal_format, internal_format, n, n, 0, 0, 6, 1, 0
    )
    return KTX1_MAGIC + header + struct.pack("<I", n * n * 4) + faces.astype("<u4").tobytes()


def test_a_ktx_cubemap_reads_back_face_by_face_and_other_formats_are_refused(tmp_path):
    faces = np.zeros((6, 4, 4), np.uint32)
    for face in range(6):
        faces[face] = _pack(15 + face % 2, 0, 15, 0, 15, 0)  # odd faces read 2.0 in red
    path = tmp_path / "sky_skybox.ktx"
    path.write_bytes(_ktx(faces))
    cube = read_ktx_cubemap(path)
    assert cube.shape == (6, 4, 4, 3)
    assert cube[:, 0, 0, 0].tolist() == [1.0, 2.0, 1.0, 2.0, 1.0, 2.0]
    path.write_bytes(_ktx(faces, internal_format=0x8058))  # GL_RGBA8
    with pytest.raises(DatasetError, match="R11F_G11F_B10F"):
        read_ktx_cubemap(path)
    path.write_bytes(b"not a ktx file at all, but long enough to have a header" * 2)
    with pytest.raises(DatasetError, match="not a KTX 1 file"):
        read_ktx_cubemap(path)


def test_the_skybox_set_renders_every_kept_sky_into_its_split_and_leaves_the_excluded_ones_out(tmp_path):
    resources = tmp_path / "resources"
    resources.mkdir()
    texel = _pack(14, 0, 13, 0, 12, 0)
    for name in ("street", *EXCLUDED):
        faces = np.full((6, 8, 8), texel, np.uint32)
        faces[2] = _pack(16, 0, 16, 0, 16, 0)  # a bright +Y (up) face: the sky
        (resources / f"{name}_skybox.ktx").write_bytes(_ktx(faces))
    manifest = build_skybox_set(tmp_path / "set", resources, views=2, seed=1, split="calib")
    assert manifest["splits"] == {"calib": 2}
    assert manifest["source"]["skyboxes"] == ["street"]
    assert sorted(p.name for p in (tmp_path / "set" / "calib").iterdir()) == ["street"]
    written = json.loads((tmp_path / "set" / "manifest.json").read_text())
    assert [f["stem"] for f in written["files"]] == ["street-v0", "street-v1"]
    assert all(f["split"] == "calib" for f in written["files"])


def test_square_training_frames_render_from_a_sky_pack_and_an_unknown_shape_is_refused(tmp_path):
    import cv2

    from model.data.open3d_skies import PACK_FORMAT, PACK_INDEX
    from model.data.panorama import frame_shapes

    pack = tmp_path / "pack"
    pack.mkdir()
    sky = np.zeros((128, 256, 3), np.uint8)
    sky[:64] = (200, 120, 40)  # BGR on disk: a blue upper hemisphere once read back as RGB
    cv2.imwrite(str(pack / "street.jpg"), sky, [cv2.IMWRITE_JPEG_QUALITY, 95])
    (pack / PACK_INDEX).write_text(json.dumps({"format": PACK_FORMAT, "skies": ["street"]}))
    manifest = build_skybox_set(tmp_path / "set", pack, views=3, seed=2, split="train", shapes=frame_shapes("square"))
    assert manifest["source"]["packed"] and manifest["frame_shapes"] == [["square", 512, 512, 1.0, 0.0]]
    assert all(f["view"]["shape"] == "square" for f in manifest["files"])
    frame = np.asarray(Image.open(tmp_path / "set" / "train" / "street" / "street-v0_leftImg8bit.png"))
    top = frame[12, 256].astype(int)  # looks ≥ 65° up (pitch ≤ 25°): the upper hemisphere
    assert top[2] > 150 and top[0] < 80  # blue in RGB: the pack's BGR JPEG was read as such
    with pytest.raises(DatasetError, match="unknown frame shape"):
        frame_shapes("square,21:9")
