"""Camera frames through the served path: is any pixel of the completed image black where the scene is not?

The frames are scikit-image photographs (the evaluation set) resized to camera sizes, with everything beyond a
circle taken away in three ways a camera does it:
- ``crisp``: pixels whose centre lies beyond the circle are black (what a mask in software does);
- ``antialiased``: each pixel keeps the share of its area inside the circle (a sharp lens rim, 4×4 supersampled);
- ``soft``: the image darkens over the last ``--soft-width`` of the radius to black (a real lens' vignetted rim).
Each is sent as PNG and as JPEG (quality 90, so the service's reduced-resolution JPEG decode is exercised), with
the circle detected by the service, as a client that does not know its lens sends it.

Reported per frame: the detected radius against the true one; the pixels of the completed image that are dark
(max channel < 8) where the photograph is lit (max channel ≥ 24) and so is the observed pixel nearest to them
(2 px inside the true rim; a dark fill that continues dark scene content is no defect); and the mean luminance of
the completed image over the truth's in a band of ±3 px around the true rim (1.0: no dark ring); and the PSNR of
the completed image over the true blind area and that band, against the photograph. Usage:

    .venv/bin/python scripts/camera_rim_check.py [--url http://127.0.0.1:PORT] [--data data/sky-calib:calib]

``--data DIR:SPLIT`` takes a derived set's frames instead (a panorama or skybox set: ground truth everywhere).
Without ``--url`` the embedded default runs in-process through ``decode_frame`` → ``Predictor``, the service's
own path; with it each frame is POSTed to ``/complete``.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
from pathlib import Path

import cv2
import numpy as np
from PIL import Image
from skimage import data as skdata

FRAMES = (  # photo, width, height, cx, cy, r
    ("coffee", 1920, 1080, 960.0, 540.0, 520.0),
    ("rocket", 1280, 960, 640.0, 480.0, 460.0),
    ("astronaut", 1920, 1080, 900.3, 551.7, 500.4),
    ("chelsea", 1280, 960, 655.5, 470.2, 430.9),
)
STYLES = ("crisp", "antialiased", "soft")
DARK, LIT = 8, 24


def coverage(width: int, height: int, cx: float, cy: float, r: float, style: str, soft_width: float) -> np.ndarray:
    """float32 [H, W] in [0, 1]: how much of each pixel the lens lets through."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    if style == "crisp":
        return (np.hypot(xx + 0.5 - cx, yy + 0.5 - cy) < r).astype(np.float32)
    sub = (np.arange(4) + 0.5) / 4
    total = np.zeros((height, width), np.float32)
    for oy in sub:
        for ox in sub:
            d = np.hypot(xx + ox - cx, yy + oy - cy)
            if style == "antialiased":
                total += d < r
            else:
                total += np.clip((r - d) / (soft_width * r), 0.0, 1.0)
    return total / 16


def photographs():
    """(name, truth, cx, cy, r) of the scikit-image photographs at camera sizes."""
    for photo, width, height, cx, cy, r in FRAMES:
        truth = np.asarray(Image.fromarray(getattr(skdata, photo)()).convert("RGB").resize((width, height)))
        yield f"{photo} {width}×{height}", truth, cx, cy, r


def derived_frames(spec: str):
    """(name, truth, cx, cy, r) of a derived set's frames (``DIR:SPLIT[:LIMIT]``) with ground truth everywhere."""
    from model.data.dataset import list_samples

    root, split, *limit = spec.split(":")
    circles = {
        entry["stem"]: entry["fov_circle"] for entry in json.loads((Path(root) / "manifest.json").read_text())["files"]
    }
    for sample in list_samples(Path(root), split)[: int(limit[0]) if limit else None]:
        truth = np.asarray(Image.open(sample.image).convert("RGB"))
        circle = circles[sample.name]
        yield sample.name, truth, circle["cx"], circle["cy"], circle["r"]


def through_lens(truth: np.ndarray, cx: float, cy: float, r: float, style: str, soft_width: float) -> np.ndarray:
    lens = coverage(truth.shape[1], truth.shape[0], cx, cy, r, style, soft_width)
    return np.rint(truth * lens[..., None]).astype(np.uint8)


def nearest_observed(truth: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """uint8 [H, W, 3]: per pixel, the truth at the nearest pixel of ``observed``."""
    _, labels = cv2.distanceTransformWithLabels(
        (~observed).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    ys, xs = np.nonzero(observed)  # DIST_LABEL_PIXEL numbers the zero pixels in row-major order from 1
    return truth[ys[labels - 1], xs[labels - 1]]


def encode(rgb: np.ndarray, fmt: str) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(rgb).save(buffer, fmt, **({"quality": 90} if fmt == "JPEG" else {}))
    return buffer.getvalue()


def in_process(blend: str | None):
    from model.frame_decode import decode_frame
    from model.predictor import Predictor

    predictor = Predictor.load(None, runtime="torch")
    if blend:
        predictor.set_blend_mode(blend)

    def complete(payload: bytes) -> tuple[np.ndarray, float]:
        decoded = decode_frame(payload, 1 << 25, model_size=predictor.spec.input_size)
        completion = predictor.complete([predictor.prepare(decoded)])[0]
        return completion.completed_image, completion.fov_circle.r

    return complete


def over_http(url: str):
    import httpx

    def complete(payload: bytes) -> tuple[np.ndarray, float]:
        response = httpx.post(f"{url}/complete", files={"image": ("f", payload)}, timeout=300)
        response.raise_for_status()
        body = response.json()
        image = Image.open(io.BytesIO(base64.b64decode(body["completed_image_png"]))).convert("RGB")
        return np.asarray(image), float(body["fov_circle"]["r"])

    return complete


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", help="a running service; default: the embedded weights in-process")
    parser.add_argument("--blend", choices=("blend", "model", "fill"), help="in-process: the blend mode to serve")
    parser.add_argument("--soft-width", type=float, default=0.02, help="the soft rim's width, share of r")
    parser.add_argument("--data", metavar="DIR:SPLIT[:LIMIT]", help="a derived set's frames instead of the photographs")
    parser.add_argument("--json", help="also write the rows here")
    args = parser.parse_args()
    complete = over_http(args.url) if args.url else in_process(args.blend)
    rows = []
    print(
        "| frame | rim | format | detected r − true r | dark where the scene is lit | rim luminance ratio | PSNR dB |"
    )
    print("|---|---|---|---:|---:|---:|---:|")
    for name, truth, cx, cy, r in derived_frames(args.data) if args.data else photographs():
        height, width = truth.shape[:2]
        yy, xx = np.mgrid[0:height, 0:width] + 0.5
        distance = np.hypot(xx - cx, yy - cy)
        band = np.abs(distance - r) <= 3
        nearest_lit = nearest_observed(truth, distance < r - 2).max(axis=2) >= LIT
        for style in STYLES:
            rgb = through_lens(truth, cx, cy, r, style, args.soft_width)
            for fmt in ("PNG", "JPEG"):
                completed, found_r = complete(encode(rgb, fmt))
                dark = int(((completed.max(axis=2) < DARK) & (truth.max(axis=2) >= LIT) & nearest_lit).sum())
                ratio = float(completed[band].mean() / max(truth[band].mean(), 1e-6))
                scored = band | (distance >= r)
                error = np.mean((completed[scored].astype(np.float64) - truth[scored]) ** 2)
                psnr = float(10 * np.log10(255.0**2 / max(error, 1e-12)))
                row = {"frame": name, "rim": style, "format": fmt,
                       "radius_error": found_r - r, "dark_pixels": dark, "rim_ratio": ratio, "psnr": psnr}  # fmt: skip
                rows.append(row)
                print(f"| {row['frame']} | {style} | {fmt} | {found_r - r:+.2f} | {dark} | {ratio:.3f} | {psnr:.2f} |")
    print(f"frames with a dark pixel: {sum(row['dark_pixels'] > 0 for row in rows)} of {len(rows)}")
    for style in STYLES:
        mean = np.mean([row["psnr"] for row in rows if row["rim"] == style])
        print(f"mean PSNR, {style} rims: {mean:.2f} dB")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(rows, handle, indent=1)


if __name__ == "__main__":
    main()
