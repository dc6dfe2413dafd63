"""PhotoSet-BF: real photographs from Debian packages as fisheye frames, for training and calibration.

The photographs (no downloads; install the packages with apt):
- ``plasma-workspace-wallpapers``: the 12 wallpapers that are photographs (the others are renders),
  LGPL-3 / CC-BY-SA per wallpaper (``metadata.json``), one ≤ 1920 px rendition each;
- ``lomiri-wallpapers-16.04``: 14 photographs, CC-BY-4.0 / CC-BY-SA-4.0 / CC0 per file (its
  ``copyright``; authors in the file names); ``umang`` is a render and left out;
- ``mate-backgrounds`` (``--calib`` only): its 12 nature photographs, GPL-2+, the calibration set of
  the served blend — never trained on;
- ``opencv-doc``: outdoor and indoor photographs of ``examples/data`` (the Leuven street pair,
  buildings, a home, aerial views, fruit, …), and frames of ``vtest.avi`` (a fixed street camera);
  BSD-3-Clause (OpenCV).

Evaluation never uses these: scikit-image's photographs (``model.data.realphoto``) and the
panorama renders (``model.data.panorama``) are the held-out sets. The frames are derived exactly as
the real-photograph set is (``derive --layout folder``, seeded per-sample lens in frame geometry,
every pixel with ground truth), into ``OUT/train`` — image-only samples for the image losses.
``build_photo_set(OUT)`` (CLI ``fishdreamer photo-set OUT``) regenerates it bit for bit from the
same package versions.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from model.data import DatasetError
from model.data.derive import derive
from model.data.distortion import FisheyeDistortion
from model.data.pngio import encode_png, read_rgb, write_atomic
from model.data.realphoto import realphoto_lens

SPLIT = "train"
DEFAULT_SEED = 7
DEFAULT_VARIANTS = 3
MAX_SIDE = 1920  # the rendition picked per wallpaper: the largest not above this
WALLPAPERS = Path("/usr/share/wallpapers")
BACKGROUNDS = Path("/usr/share/backgrounds")
OPENCV_DATA = Path("/usr/share/doc/opencv-doc/examples/data")
PLASMA_PHOTOS = (
    "BytheWater", "ColdRipple", "ColorfulCups", "DarkestHour", "EveningGlow", "FallenLeaf", "Grey", "Kite",
    "OneStandsOut", "Path", "Volna", "summer_1am",
)  # fmt: skip
LOMIRI_RENDERS = ("umang_by_Abhishek_Mudgal",)
OPENCV_PHOTOS = (
    "leuvenA", "leuvenB", "building", "home", "aero1", "aero3", "fruits", "orange", "apple", "baboon", "butterfly",
    "messi5", "graf1", "graf3", "box_in_scene", "basketball1", "basketball2",
)  # fmt: skip
VIDEO_FRAMES = (0, 200, 400, 600)  # of vtest.avi: the same street at four times
# Calibration photographs (``--calib``): never trained on, never evaluated on — the served blend's table is
# fit on them (mate-backgrounds' nature photographs, GPL-2+ per its copyright file).
MATE_NATURE = Path("/usr/share/backgrounds/mate/nature")
PACK_INDEX = "photos.json"
PACK_FORMAT = "fishdreamer-photo-pack/1"
PACK_JPEG_QUALITY = 95  # the 40 training photographs in ~17 MB (PNG: 76 MB; a device call carries 64 MiB in all)


def _plasma_rendition(name: str) -> Path | None:
    images = WALLPAPERS / name / "contents" / "images"
    candidates = []
    for path in images.glob("*.*"):
        try:
            width, height = (int(v) for v in path.stem.split("x"))
        except ValueError:
            continue
        if max(width, height) <= MAX_SIDE:
            candidates.append((width * height, path))
    return max(candidates)[1] if candidates else None


def _plasma_licence(name: str) -> str:
    try:
        plugin = json.loads((WALLPAPERS / name / "metadata.json").read_text())["KPlugin"]
        return f"{plugin.get('License', 'unknown')}, {plugin['Authors'][0]['Name']}"
    except (OSError, KeyError, IndexError, json.JSONDecodeError):
        return "unknown"


def calib_sources() -> list[tuple[str, Path, str]]:
    """(name, path, licence) of the calibration photographs (mate-backgrounds)."""
    found = [(f"mate-{p.stem}", p, "GPL-2+ (mate-backgrounds)") for p in sorted(MATE_NATURE.glob("*.jpg"))]
    if not found:
        raise DatasetError("no calibration photographs found: apt-get install mate-backgrounds")
    return found


def photo_sources() -> list[tuple[str, Path, str]]:
    """(name, path, licence) of every training photograph found; none at all is an error."""
    found: list[tuple[str, Path, str]] = []
    for name in PLASMA_PHOTOS:
        path = _plasma_rendition(name)
        if path is not None:
            found.append((f"plasma-{name}", path, _plasma_licence(name)))
    for path in sorted(BACKGROUNDS.glob("*_by_*.jpg")):
        if path.stem not in LOMIRI_RENDERS:
            found.append((f"lomiri-{path.stem}", path, "lomiri-wallpapers-16.04 copyright file (CC-BY/CC-BY-SA/CC0)"))
    for name in OPENCV_PHOTOS:
        path = OPENCV_DATA / f"{name}.jpg"
        if path.is_file():
            found.append((f"opencv-{name}", path, "BSD-3-Clause (opencv-doc)"))
    if not found:
        raise DatasetError(
            "no photographs found: apt-get install plasma-workspace-wallpapers lomiri-wallpapers-16.04 opencv-doc"
        )
    return found


def _video_frames() -> list[tuple[str, np.ndarray]]:
    capture = cv2.VideoCapture(str(OPENCV_DATA / "vtest.avi"))
    frames = []
    for index in VIDEO_FRAMES:
        capture.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, bgr = capture.read()
        if ok:
            frames.append((f"opencv-vtest-{index:04d}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
    capture.release()
    return frames


def photographs(calib: bool = False) -> list[tuple[str, np.ndarray, str, str]]:
    """(name, RGB ≤ ``MAX_SIDE`` px, origin, licence) of every photograph the packages hold."""
    sources = calib_sources() if calib else photo_sources()
    images = [(name, read_rgb(path), str(path), licence) for name, path, licence in sources]
    if not calib:
        video = str(OPENCV_DATA / "vtest.avi")
        images += [(name, rgb, video, "BSD-3-Clause (opencv-doc)") for name, rgb in _video_frames()]
    found = []
    for name, rgb, origin, licence in images:
        scale = MAX_SIDE / max(rgb.shape[:2])
        if scale < 1:
            rgb = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        found.append((name, np.ascontiguousarray(rgb), origin, licence))
    return found


def packed_photographs(pack: Path, calib: bool = False) -> list[tuple[str, np.ndarray, str, str]]:
    """The same records read from a pack that ``write_photo_pack`` wrote (for a machine without the packages)."""
    index = Path(pack) / PACK_INDEX
    if not index.is_file():
        raise DatasetError(f"{pack} holds no {PACK_INDEX}; write one with scripts/gpu_pack")
    entries = json.loads(index.read_text())
    if entries.get("format") != PACK_FORMAT:
        raise DatasetError(f"{index} is not a {PACK_FORMAT} index")
    if bool(entries.get("calib")) != calib:  # calibration and training photographs never stand in for each other
        kinds = ("training", "calibration")
        raise DatasetError(
            f"{pack} holds the {kinds[bool(entries.get('calib'))]} photographs, not the {kinds[calib]} ones"
        )
    return [(e["name"], read_rgb(Path(pack) / e["file"]), e["origin"], e["licence"]) for e in entries["files"]]


def write_photo_pack(pack: Path, calib: bool = False, quality: int = PACK_JPEG_QUALITY) -> dict[str, object]:
    """The photographs as JPEG (quality ``quality``) plus an index of names, origins and licences: a few MB
    that travel where Debian's packages cannot be installed (a borrowed GPU machine without registries)."""
    pack = Path(pack)
    files = []
    for name, rgb, origin, licence in photographs(calib):
        ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise DatasetError(f"cannot encode {name} as JPEG")
        write_atomic(pack / f"{name}.jpg", data.tobytes())
        files.append({"name": name, "file": f"{name}.jpg", "origin": origin, "licence": licence})
    index = {"format": PACK_FORMAT, "jpeg_quality": quality, "calib": calib, "files": files}
    write_atomic(pack / PACK_INDEX, (json.dumps(index, indent=1) + "\n").encode())
    return index


def export_photographs(source: Path, calib: bool = False, pack: Path | None = None) -> list[dict[str, str]]:
    """Write each photograph (RGB, ≤ ``MAX_SIDE`` px) to ``source/images/<name>.png``; returns their records.
    ``pack``: read them from a photo pack instead of the Debian packages."""
    records = []
    for name, rgb, origin, licence in packed_photographs(pack, calib) if pack is not None else photographs(calib):
        write_atomic(Path(source) / "images" / f"{name}.png", encode_png(rgb, rgb=True))
        records.append({"name": name, "origin": origin, "licence": licence})
    return records


def build_photo_set(
    out: Path, variants: int = DEFAULT_VARIANTS, seed: int = DEFAULT_SEED, size: int = 512, workers: int = 1,
    progress: bool = True, calib: bool = False, pack: Path | None = None,
) -> dict[str, object]:  # fmt: skip
    """Export the photographs (``calib``: the calibration ones; ``pack``: those of a photo pack) and derive them
    into ``out/train`` (``out/calib``)."""
    out = Path(out)
    photos = export_photographs(out / "source", calib, pack)
    origin = f"photo pack {pack} (JPEG of the debian packages' photographs)" if pack is not None else "debian packages"
    record = {"path": "source", "layout": "folder", "photographs": origin, "files": photos}
    return derive(
        out / "source", out, "folder", FisheyeDistortion(size=size), workers, splits=("calib" if calib else SPLIT,),
        progress=progress, source_record=record, lens=realphoto_lens(seed), variants=variants,
    )  # fmt: skip
