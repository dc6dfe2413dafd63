"""The demo page: ``GET /`` (the page), ``GET /static/...`` (its assets) and ``GET /samples``.

Everything the page needs ships inside the package (no CDN), so it works offline. The page itself
talks only to the public API (``POST /complete``, ``GET /v1/model``).
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse, HTMLResponse
from PIL import Image, UnidentifiedImageError
from pydantic import BaseModel

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
SAMPLES_DIR = STATIC_DIR / "samples"
TRUTH_DIRNAME = "truth"  # samples/truth/<stem>.image.jpg and <stem>.label.png: optional ground truth
SAMPLE_SUFFIXES = (".png", ".jpg", ".jpeg")
# Assets change with the code, not per request: let the browser revalidate instead of guessing.
_NO_CACHE = {"Cache-Control": "no-cache"}

router = APIRouter()


class Sample(BaseModel):
    """One bundled fisheye frame the page offers instead of an upload."""

    name: str
    url: str
    width: int
    height: int
    bytes: int
    truth_image_url: str | None = None  # the complete fisheye image, for PSNR / SSIM
    truth_label_url: str | None = None  # its trainId label PNG (255 = void), for mIoU


@router.get("/", response_class=HTMLResponse, include_in_schema=False)
def demo_page() -> FileResponse:
    return FileResponse(STATIC_DIR / "index.html", media_type="text/html", headers=_NO_CACHE)


@router.get("/static/{asset_path:path}", include_in_schema=False)
def static_asset(asset_path: str) -> FileResponse:
    asset = _resolve_asset(asset_path)
    if asset is None:
        raise HTTPException(status_code=404, detail=f"no static file {asset_path[:200]!r}")
    return FileResponse(asset, headers=_NO_CACHE)


@router.get("/samples", response_model=list[Sample], tags=["demo"])
def list_samples() -> list[Sample]:
    """The bundled sample frames (SynthStreet fisheye renders), for the demo page and quick tries."""
    return bundled_samples()


def bundled_samples(samples_dir: Path = SAMPLES_DIR) -> list[Sample]:
    samples = []
    for path in sorted(samples_dir.glob("*")):
        if path.suffix.lower() not in SAMPLE_SUFFIXES or not path.is_file():
            continue
        try:
            with Image.open(path) as image:  # header only: no pixels are decoded
                width, height = image.size
        except (OSError, UnidentifiedImageError):
            continue  # a stray non-image file is not a sample
        truth_image = _first_existing(samples_dir / TRUTH_DIRNAME, path.stem + ".image", SAMPLE_SUFFIXES)
        truth_label = _first_existing(samples_dir / TRUTH_DIRNAME, path.stem + ".label", (".png",))
        samples.append(
            Sample(
                name=path.name,
                url=f"/static/samples/{path.name}",
                width=width,
                height=height,
                bytes=path.stat().st_size,
                truth_image_url=truth_image and f"/static/samples/{TRUTH_DIRNAME}/{truth_image.name}",
                truth_label_url=truth_label and f"/static/samples/{TRUTH_DIRNAME}/{truth_label.name}",
            )
        )
    return samples


def _first_existing(folder: Path, stem: str, suffixes: tuple[str, ...]) -> Path | None:
    return next((folder / (stem + s) for s in suffixes if (folder / (stem + s)).is_file()), None)


def _resolve_asset(asset_path: str) -> Path | None:
    """The file under STATIC_DIR that ``asset_path`` names, or None (missing, a folder, outside, or no
    valid file name at all: a NUL byte, an over-long name)."""
    try:
        candidate = (STATIC_DIR / asset_path).resolve()
        if not candidate.is_relative_to(STATIC_DIR) or not candidate.is_file():
            return None
    except (ValueError, OSError):  # the OS cannot even look the name up: it names no file of ours
        return None
    return candidate
