"""Evaluate a model (through ``model.predictor.Predictor``) or a classical baseline on a derived set.

Each sample is fed as the paper's task poses it: the complete fisheye image with its blind area
zeroed, and the FoV circle the data set's manifest records (estimated from the sample's mask only
for sets whose manifest has none). The completion is compared with the
complete image and label map: PSNR, SSIM, FID (only with user-supplied Inception weights) and mIoU
as in the paper's Table 2, plus the same restricted to the blind area (beyond-FoV) and the in-FoV
mIoU, and the CIEDE2000 colour error over the blind area. See ``model.metrics`` for the exact
definitions.

Image-only sets (e.g. the real-photograph set, ``model.data.realphoto``) get the image metrics only;
their label columns are n/a. Where the manifest records a sample's own FoV circle (sets derived
with a lens variation, whose circles may be clipped by the frame) that circle is used; otherwise it
is estimated from the mask. ``outputs`` writes each completion (and label map) as PNGs, which the
model card's picture sheet is made from.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from tqdm import tqdm

from model.baselines import BaselineSpec, PolarMajority, complete_image, parse_baseline
from model.data import MANIFEST_NAME, DatasetError
from model.data.dataset import DerivedSample, list_samples, load_sample
from model.frame import FovCircle
from model.labels import VOID
from model.metrics import CompletionMeter, FidAccumulator, InceptionFeatures

FIT_SPLIT = "train"


def circle_from_mask(blind: np.ndarray) -> FovCircle:
    """The FoV circle of a blind mask: centroid of the observed pixels, radius from their area."""
    observed = ~np.asarray(blind, dtype=bool)
    count = int(observed.sum())
    if count == 0:
        raise DatasetError("the sample's mask is blind everywhere; it has no FoV circle")
    ys, xs = np.nonzero(observed)
    return FovCircle(cx=float(xs.mean()) + 0.5, cy=float(ys.mean()) + 0.5, r=math.sqrt(count / math.pi))


class RecordedCircle:
    """The FoV circle a derived set's manifest records (``fov_circle``, for its ``distortion.size``)."""

    def __init__(self, data: Path) -> None:
        try:
            manifest = json.loads((Path(data) / MANIFEST_NAME).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{Path(data) / MANIFEST_NAME} is unreadable: {exc}") from None
        record, size = manifest.get("fov_circle"), manifest.get("distortion", {}).get("size")
        self.circle = FovCircle(float(record["cx"]), float(record["cy"]), float(record["r"])) if record else None
        self.shape = (int(size), int(size)) if size else None
        self.source = "manifest" if self.circle else "estimated from each sample's mask"

    def for_sample(self, blind: np.ndarray) -> FovCircle:
        if self.circle is not None and (self.shape is None or blind.shape == self.shape):
            return self.circle
        return circle_from_mask(blind)  # no recorded circle (or a sample of another size): estimate


def portable_path(path: str | Path) -> str:
    """``path`` relative to the working directory when inside it: a committed result names no one's checkout."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def ground_truth_mask(image: np.ndarray, label: np.ndarray | None) -> np.ndarray | None:
    """bool [H, W]: pixels with ground truth — all of an image-only sample; not black-and-void in a labelled one
    (the rule ``model.train.trainer.has_truth`` applies to the losses)."""
    if label is None:
        return None
    return (image.max(axis=2) > 0) | (label != VOID)


def prepare_sample(predictor, image: np.ndarray, blind: np.ndarray, circle: FovCircle):
    """A derived sample as the predictor is fed it: blind area zeroed, the release's square path when inscribed."""
    from PIL import Image

    observed = np.where(blind[..., None], 0, image).astype(np.uint8)
    if image.shape[0] == image.shape[1] and _is_inscribed(circle, image.shape[0]):
        return predictor.prepare_square(observed, blind.astype(np.uint8))
    return predictor.prepare(Image.fromarray(observed), circle)


def _is_inscribed(circle: FovCircle, side: int) -> bool:
    half = side / 2.0
    return abs(circle.cx - half) < 1.0 and abs(circle.cy - half) < 1.0 and abs(circle.r - half) < 1.5


def _samples(data: Path, split: str, limit: int | None) -> list[DerivedSample]:
    if not (Path(data) / MANIFEST_NAME).is_file():
        raise DatasetError(f"{data} is not a derived set (no {MANIFEST_NAME}); create one with `fishdreamer derive`")
    samples = list_samples(Path(data), split)
    return samples[:limit] if limit else samples


def recorded_circles(data: Path) -> dict[tuple[str, str, str], FovCircle]:
    """FoV circles the manifest records per sample (split, city, stem); empty for fixed-geometry sets."""
    files = json.loads((Path(data) / MANIFEST_NAME).read_text()).get("files", [])
    return {
        (entry["split"], entry["city"], entry["stem"]): FovCircle(**entry["fov_circle"])
        for entry in files
        if entry.get("fov_circle")
    }


def _circle(
    circles: dict[tuple[str, str, str], FovCircle], split: str, sample: DerivedSample, blind: np.ndarray,
    recorded: RecordedCircle,
) -> FovCircle:  # fmt: skip
    """The sample's own recorded circle (lens-varied sets), else the set's (``RecordedCircle``)."""
    return circles.get((split, sample.city, sample.name)) or recorded.for_sample(blind)


def _save_outputs(
    outputs: Path | None, sample: DerivedSample, completed: np.ndarray, predicted: np.ndarray | None
) -> None:
    if outputs is None:
        return
    from model.data.pngio import encode_png, write_atomic

    write_atomic(Path(outputs) / f"{sample.name}_completed.png", encode_png(completed, rgb=True))
    if predicted is not None:
        write_atomic(Path(outputs) / f"{sample.name}_label.png", encode_png(np.asarray(predicted, dtype=np.uint8)))


def _resolve_device(device: str) -> str:
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


# --- the ring tables -----------------------------------------------------------------------------
def _listing_digest(samples: list[DerivedSample]) -> str:
    return hashlib.sha256("\n".join(f"{s.city}/{s.name}" for s in samples).encode()).hexdigest()


def fit_segmenter(data: Path, spec: BaselineSpec, progress: bool = True) -> PolarMajority:
    """Fit the majority table of ``spec`` on the data set's training split."""
    samples = list_samples(Path(data), FIT_SPLIT)
    rings, sectors = spec.cells
    recorded = RecordedCircle(Path(data))

    def labelled() -> Iterator[tuple[np.ndarray, FovCircle]]:
        for sample in tqdm(samples, desc=f"fit {spec.segmenter}", unit="sample", disable=not progress):
            _, label, blind = load_sample(sample)
            yield label, recorded.for_sample(blind)

    return PolarMajority.fit(labelled(), rings, sectors)


def load_or_fit_segmenter(
    data: Path, spec: BaselineSpec, table_path: Path | None = None, progress: bool = True
) -> tuple[PolarMajority, str]:
    """An explicit table, else the cached fit in ``DATA/baselines/``, else a fresh fit (then cached).

    The cache remembers which training samples it was fitted on and is refitted when they change.
    """
    if table_path is not None:
        table = PolarMajority.load(table_path)
        if (table.rings, table.sectors) != spec.cells:
            raise DatasetError(
                f"{table_path} has {table.rings} rings × {table.sectors} sectors; {spec.segmenter} uses "
                f"{spec.cells[0]} × {spec.cells[1]}"
            )
        return table, str(table_path)
    if not (Path(data) / FIT_SPLIT).is_dir():
        raise DatasetError(
            f"{spec.segmenter} is fitted on {data}/{FIT_SPLIT}, which does not exist; pass --table with a fitted table"
        )
    cache = Path(data) / "baselines" / f"{spec.segmenter}.json"
    digest = _listing_digest(list_samples(Path(data), FIT_SPLIT))
    if cache.is_file():
        try:
            if json.loads(cache.read_text()).get("fitted_on", {}).get("listing_sha256") == digest:
                return PolarMajority.load(cache), str(cache)
        except (OSError, json.JSONDecodeError):
            pass  # an unreadable cache is simply refitted
    table = fit_segmenter(Path(data), spec, progress)
    payload = table.to_json()
    payload["fitted_on"] = {"split": FIT_SPLIT, "listing_sha256": digest}
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(payload) + "\n")
    return table, str(cache)


# --- evaluation loops ----------------------------------------------------------------------------
def _fid(fid_weights: Path | None, device: str) -> FidAccumulator | None:
    return FidAccumulator(InceptionFeatures(fid_weights, _resolve_device(device))) if fid_weights else None


def _result(
    kind: str, name: str, data: Path, split: str, meter: CompletionMeter, fid: FidAccumulator | None,
    started: float, details: dict[str, object],
) -> dict[str, object]:  # fmt: skip
    summary = meter.summary()
    return {
        "method": kind,
        "name": name,
        "data": str(data),
        "split": split,
        "fid": fid.value() if fid is not None else None,
        **summary,
        "seconds": round(time.perf_counter() - started, 2),
        "details": details,
    }


def evaluate_baseline(
    data: Path,
    baseline: str,
    split: str = "val",
    table_path: Path | None = None,
    limit: int | None = None,
    fid_weights: Path | None = None,
    device: str = "auto",
    progress: bool = True,
    outputs: Path | None = None,
    feature_distance: bool = False,
) -> dict[str, object]:
    """An image-only set scores the image completer alone (no segmenter is fitted; named by the completer)."""
    spec = parse_baseline(baseline)
    samples = _samples(data, split, limit)
    image_only = all(s.label is None for s in samples)
    table, table_source = (None, None) if image_only else load_or_fit_segmenter(Path(data), spec, table_path, progress)
    circles = recorded_circles(Path(data))
    fid = _fid(fid_weights, device)
    recorded = RecordedCircle(Path(data))
    meter = CompletionMeter(feature_distance)
    started = time.perf_counter()
    for sample in tqdm(samples, desc=f"evaluate {spec.name}", unit="sample", disable=not progress):
        image, label, blind = load_sample(sample)
        circle = _circle(circles, split, sample, blind, recorded)
        observed = np.where(blind[..., None], 0, image).astype(np.uint8)  # the baseline never sees the blind area
        completed = complete_image(spec.image, observed, blind, circle)
        predicted = table.predict(image.shape[0], image.shape[1], circle) if table is not None else None
        meter.update(image, completed, label, predicted, blind, ground_truth_mask(image, label))
        _save_outputs(outputs, sample, completed, predicted)
        if fid is not None:
            fid.update(image[None], completed[None])
    details = {
        "image": spec.image, "segmenter": None if image_only else spec.segmenter, "table": table_source,
        "fov_circle": "per sample (manifest)" if circles else recorded.source,
    }  # fmt: skip
    name = spec.image if image_only else spec.name
    return _result("baseline", name, Path(data), split, meter, fid, started, details)


def evaluate_predictor(
    data: Path,
    weights: Path | None = None,
    split: str = "val",
    limit: int | None = None,
    batch_size: int = 4,
    device: str = "auto",
    runtime: str = "torch",
    precision: str = "fp32",
    fid_weights: Path | None = None,
    progress: bool = True,
    predictor=None,
    outputs: Path | None = None,
    blend: str | None = None,
    feature_distance: bool = False,
) -> dict[str, object]:
    """Evaluate ``weights`` (None: the embedded default) or an already loaded ``predictor``; ``blend``
    overrides the weights' blend mode (``model.blend``: blend, model, fill) for this evaluation;
    ``feature_distance`` adds ``model.feature_distance`` over the blind area."""
    from model.predictor import Predictor

    if batch_size < 1:
        raise DatasetError(f"batch size must be at least 1, got {batch_size}")
    samples = _samples(data, split, limit)  # a bad set fails before the model loads
    if predictor is None:
        predictor = Predictor.load(weights, runtime=runtime, device=device, precision=precision)
    served_blend = predictor.blend
    if blend is not None:
        predictor.set_blend_mode(blend)
    try:
        return _evaluate_loaded(
            predictor, data, split, samples, batch_size, device, fid_weights, progress, outputs, feature_distance
        )
    finally:
        predictor.blend = served_blend  # a caller's predictor keeps serving as it did


def _evaluate_loaded(
    predictor, data: Path, split: str, samples: list[DerivedSample], batch_size: int, device: str,
    fid_weights: Path | None, progress: bool, outputs: Path | None, feature_distance: bool = False,
) -> dict[str, object]:  # fmt: skip
    circles = recorded_circles(Path(data))
    fid = _fid(fid_weights, device)
    recorded = RecordedCircle(Path(data))
    meter = CompletionMeter(feature_distance)
    started = time.perf_counter()
    bar = tqdm(total=len(samples), desc=f"evaluate {predictor.spec.variant}", unit="sample", disable=not progress)
    for first in range(0, len(samples), batch_size):
        chunk = samples[first : first + batch_size]
        batch = [load_sample(s) for s in chunk]
        frames = [
            prepare_sample(predictor, image, blind, _circle(circles, split, sample, blind, recorded))
            for sample, (image, _, blind) in zip(chunk, batch, strict=True)
        ]
        completions = predictor.complete(frames)
        for sample, (image, label, blind), completion in zip(chunk, batch, completions, strict=True):
            meter.update(
                image, completion.completed_image, label, completion.label_map, blind, ground_truth_mask(image, label)
            )
            _save_outputs(outputs, sample, completion.completed_image, completion.label_map)
            if fid is not None:
                fid.update(image[None], completion.completed_image[None])
        bar.update(len(batch))
    bar.close()
    spec = predictor.spec
    details = {
        "variant": spec.variant, "input_size": spec.input_size, "runtime": spec.runtime, "device": spec.device,
        "precision": spec.precision, "weights": portable_path(spec.weights_path), "weights_sha256": spec.weights_sha256,
        "fov_circle": recorded.source, "blend": predictor.blend.mode,
        "void_beyond_fov": predictor.blend.void_beyond_fov,  # the label rule the mIoU was measured under
    }  # fmt: skip
    name = spec.variant if predictor.blend.mode == "blend" else f"{spec.variant} ({predictor.blend.mode} only)"
    return _result("model", name, Path(data), split, meter, fid, started, details)


# --- presentation --------------------------------------------------------------------------------
_COLUMNS = (
    ("PSNR", "psnr", "{:.2f}"),
    ("SSIM", "ssim", "{:.3f}"),
    ("FID", "fid", "{:.2f}"),
    ("mIoU", "miou", "{:.2f}"),
    ("PSNR blind", "psnr_blind", "{:.2f}"),
    ("SSIM blind", "ssim_blind", "{:.3f}"),
    ("ΔE00 blind", "ciede2000_blind", "{:.2f}"),
    ("FD blind", "feature_distance_blind", "{:.3f}"),
    ("mIoU in-FoV", "miou_in_fov", "{:.2f}"),
    ("mIoU beyond-FoV", "miou_beyond_fov", "{:.2f}"),
)


def format_table(results: list[dict[str, object]]) -> str:
    """A Markdown table: the paper's Table 2 columns, then the blind-area (beyond-FoV) ones; n/a where a
    metric does not apply (e.g. mIoU on an image-only set)."""
    header = "| Method | " + " | ".join(title for title, _, _ in _COLUMNS) + " | n |"
    rule = "|---|" + "---:|" * (len(_COLUMNS) + 1)
    rows = [header, rule]
    for result in results:
        cells = [
            "n/a" if result.get(key) is None else fmt.format(result[key]) for _, key, fmt in _COLUMNS
        ]  # fmt: skip
        rows.append(f"| {result['name']} | " + " | ".join(cells) + f" | {result['count']} |")
    return "\n".join(rows)
