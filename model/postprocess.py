"""Map a runtime's raw outputs back onto the input frame and composite them with what was observed.

Decisions:
- ``completed = input`` wherever the input pixel's centre is inside the FoV circle (exactly, byte
  for byte: the observed pixels are copied, only the blind ring is resampled from the model's image),
  except, when the circle was detected, pixels just inside its rim as dark as the border beyond it: those
  are border the fit took in, and are completed (``model.fov.border_pixels_inside``).
- Labels are the argmax of the logits bilinearly resampled to input pixels (as the release does),
  computed exactly but only where the four model pixels around an input pixel disagree: where they
  agree, that class wins every convex combination of their logits. Noisy logits (most quads
  mixed) take a dense path instead: each class resized once, a running argmax.
- Confidence is the model-size softmax maximum, resampled bilinearly.
- With the blend's ``void_beyond_fov`` false, a blind pixel labelled void gets the best real class and the
  model's probability of it (the segmentation learned void from its training frames' corners; the scene
  goes on there). The blend keeps reading the softmax maximum, so the completed image does not change.
- A fill variant's image is a residual on a classical fill (``model.fill``): the ring is that fill
  computed again at the input's resolution plus the resampled residual (prediction − model-size
  fill), so an untrained residual gives the full-resolution classical fill, not its 256 px blur.
- Every blind pixel gets content (``model.blend``): the model's ring mixed with a classical fill
  inside the canvas by the weights' calibrated blend table, the fill alone beyond it (the side
  bands of a non-square camera frame, clipped circles). ``Completion.source_map`` says per pixel what
  the completed image holds (observed, model, fill); ``summarize`` reports the fractions.
- Pixels outside the canvas have no model output, so their confidence is 0, and their label is filled
  too: that of the nearest canvas pixel (edge replication; the canvas is an axis-aligned rectangle), a
  real class where the blend allows no void beyond the FoV.
  On SynthStreet-BF's calibration frames cut to 16:9, that extension of the true canvas labels is right
  on 73 % of the side bands' pixels (a radial one on 71 %, void on none): ``scripts/side_band_labels.py``.
"""

from __future__ import annotations

import cv2
import numpy as np

from model.blend import (
    SOURCE_FILL,
    SOURCE_MODEL,
    SOURCE_OBSERVED,
    BlendPolicy,
    deblock,
    frame_fill,
    mix_ring,
    model_weight,
    normalised_radius,
    source_map,
)
from model.fov import border_pixels_inside, inside_circle_mask
from model.frame import Completion, FrameGeometry, PreparedFrame
from model.labels import CLASS_NAMES, MODEL_VOID_INDEX, NUM_CLASSES, VOID
from model.spare import SpareCores, beside

_MAX_CANDIDATES = 3  # classes evaluated per mixed model quad before falling back to all of them
_DENSE_FRACTION = 0.3  # above this share of mixed pixels, the sparse label resampling is slower
_DENSE_BAND_ELEMENTS = 1 << 22  # floats per band of the dense path (16 MiB), bounds its memory


def _region(geometry: FrameGeometry) -> tuple[int, int, int, int]:
    """The canvas' overlap with the input (x0, y0, x1, y1), in input pixels."""
    width, height = geometry.input_size
    left, top, right, bottom = geometry.crop_box
    return max(left, 0), max(top, 0), min(right, width), min(bottom, height)


def labels_beyond_canvas(label_map: np.ndarray, region: tuple[int, int, int, int], void: bool = True) -> np.ndarray:
    """uint8 [H, W]: ``label_map`` with each pixel outside ``region`` (the canvas in the frame) given the label
    of the region's nearest pixel, so a camera frame's side bands carry the scene's labels, not void. With
    ``void`` false (the blend's ``void_beyond_fov``), an edge pixel the model called void (an observed one where
    the circle touches the canvas' side) passes on the nearest real label instead: the bands are blind."""
    height, width = label_map.shape
    x0, y0, x1, y1 = region
    if x1 <= x0 or y1 <= y0 or (x0, y0, x1, y1) == (0, 0, width, height):
        return label_map
    inside = source = np.ascontiguousarray(label_map[y0:y1, x0:x1])
    edges = (inside[:, 0], inside[:, -1], inside[0], inside[-1])
    if not void and any((edge == VOID).any() for edge in edges) and not (inside == VOID).all():
        _, nearest = cv2.distanceTransformWithLabels(
            (inside != VOID).astype(np.uint8) ^ 1, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
        )  # fmt: skip
        rows, cols = np.nonzero(inside != VOID)  # DIST_LABEL_PIXEL numbers the zero pixels in row-major order
        source = inside[rows[nearest - 1], cols[nearest - 1]]
    out = cv2.copyMakeBorder(source, y0, height - y1, x0, width - x1, cv2.BORDER_REPLICATE)
    if source is not inside:
        out[y0:y1, x0:x1] = inside  # the canvas keeps the model's labels, its void in the FoV included
    return out


def _sample_axis(start: int, stop: int, origin: int, scale: float, size: int) -> tuple[np.ndarray, ...]:
    """For input pixels [start, stop) of one axis: model-grid neighbours i0, i1 and the weight of i1."""
    position = (np.arange(start, stop, dtype=np.float64) + 0.5 - origin) * scale - 0.5
    position = np.clip(position, 0.0, size - 1.0)  # edge replication, like cv2's resize
    i0 = np.floor(position).astype(np.intp)
    i1 = np.minimum(i0 + 1, size - 1)
    return i0, i1, (position - i0).astype(np.float32)


def _argmax_and_max(logits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[K, ...] → (argmax uint8, max float32) over axis 0, one vectorised pass per class."""
    best = logits[0].astype(np.float32, copy=True)
    index = np.zeros(best.shape, dtype=np.uint8)
    for k in range(1, logits.shape[0]):
        better = logits[k] > best
        index[better] = k
        np.maximum(best, logits[k], out=best)
    return index, best


def _resampled_labels(
    logits: np.ndarray, model_index: np.ndarray, geometry: FrameGeometry, region: tuple[int, int, int, int]
) -> np.ndarray:
    """Model class indices on the input pixels of ``region``: the argmax of the bilinearly resampled logits."""
    x0, y0, x1, y1 = region
    left, top, right, _ = geometry.crop_box
    size = geometry.model_size
    scale = size / (right - left)
    rows = _sample_axis(y0, y1, top, scale, size)
    cols = _sample_axis(x0, x1, left, scale, size)
    index_region = _resampled_argmax(logits, model_index, rows, cols)
    if index_region is None and (right - left) ** 2 <= 4 * (x1 - x0) * (y1 - y0):
        index_region = _canvas_resampled_argmax(logits, geometry, region)
    elif index_region is None:
        index_region = _dense_resampled_argmax(logits, rows, cols)
    return index_region


def _no_void_beyond_fov(
    logits: np.ndarray, max_logit: np.ndarray, top_probability: np.ndarray, geometry: FrameGeometry,
    region: tuple[int, int, int, int], blind_mask: np.ndarray, label_map: np.ndarray, confidence: np.ndarray,
) -> None:  # fmt: skip
    """Every blind pixel labelled void gets the best real class instead (in place), with the model's probability
    of that class as its confidence, as every other pixel has for its label: low where the model saw void.
    ``max_logit`` / ``top_probability``: the model-size max logit and softmax max of the first label pass.
    A second label pass over the box of the pixels that need it."""
    x0, y0, x1, y1 = region
    needed = (label_map[y0:y1, x0:x1] == VOID) & blind_mask[y0:y1, x0:x1].astype(bool)
    ys, xs = np.nonzero(needed)
    if ys.size == 0:
        return
    top, left, bottom, right = ys.min(), xs.min(), ys.max() + 1, xs.max() + 1
    box = (x0 + left, y0 + top, x0 + right, y0 + bottom)
    real = logits[:NUM_CLASSES]
    real_index, best_real = _argmax_and_max(real)
    index = _resampled_labels(real, real_index, geometry, box)
    probability = np.exp(best_real - max_logit) * top_probability  # p(best real class) of all classes
    share = np.clip(_warp_to_region(probability, geometry, box), 0.0, 1.0)
    here = needed[top:bottom, left:right]
    label_map[y0 + top : y0 + bottom, x0 + left : x0 + right][here] = index[here]
    confidence[y0 + top : y0 + bottom, x0 + left : x0 + right][here] = share[here]


def _softmax_max(logits: np.ndarray, max_logit: np.ndarray) -> np.ndarray:
    total = np.zeros(max_logit.shape, dtype=np.float32)
    term = np.empty_like(total)
    for k in range(logits.shape[0]):
        np.subtract(logits[k], max_logit, out=term)
        np.exp(term, out=term)
        total += term
    return 1.0 / total


def _uniform_quads(index: np.ndarray) -> np.ndarray:
    """bool [S, S]: the 2×2 model pixels starting at (i, j) (edge-replicated) share one class."""
    padded = np.pad(index, ((0, 1), (0, 1)), mode="edge")
    here = padded[:-1, :-1]
    return (here == padded[:-1, 1:]) & (here == padded[1:, :-1]) & (here == padded[1:, 1:])


def _bilinear_argmax(corners: np.ndarray, fy: np.ndarray, fx: np.ndarray) -> np.ndarray:
    """corners [4, L, N] (top-left, top-right, bottom-left, bottom-right) → argmax over L of the mix."""
    upper = corners[0] + fx * (corners[1] - corners[0])
    lower = corners[2] + fx * (corners[3] - corners[2])
    upper += fy * (lower - upper)
    return _argmax_and_max(upper)[0]


def _top_classes(upper: np.ndarray, count: int) -> np.ndarray:
    """[K, M] → [count, M] indices of the largest entries per column (count rounds of argmax)."""
    work = upper.copy()
    columns = np.arange(upper.shape[1])
    picked = np.empty((count, upper.shape[1]), dtype=np.intp)
    for rank in range(count):
        picked[rank] = _argmax_and_max(work)[0]
        work[picked[rank], columns] = -np.inf
    return picked


def _resampled_argmax(logits: np.ndarray, index: np.ndarray, rows: tuple, cols: tuple) -> np.ndarray | None:
    """Argmax of the bilinearly resampled logits on the (rows × cols) input grid, as model indices.

    Only "mixed" model quads (corners of different classes) need work. In each, a class can win
    only if its largest corner logit reaches the best smallest-corner logit of any class; usually
    2-3 classes do, so the mix is evaluated for the ``_MAX_CANDIDATES`` best and for all classes
    only in the rare quads with more. Returns None when most pixels are mixed (see ``_DENSE_FRACTION``).
    """
    y0, wy = rows[0], rows[2]
    x0, wx = cols[0], cols[2]
    labels = np.ascontiguousarray(index[y0][:, x0])
    mixed = ~_uniform_quads(index)
    pixels = np.flatnonzero(mixed[y0][:, x0])
    if pixels.size == 0:
        return labels
    if pixels.size > _DENSE_FRACTION * labels.size:
        return None  # noisy logits: resampling every class densely is cheaper
    ys, xs = np.divmod(pixels, labels.shape[1])
    size, classes = index.shape[0], logits.shape[0]
    quad_rows, quad_cols = np.nonzero(mixed)
    quad_id = np.full((size, size), -1, dtype=np.intp)
    quad_id[quad_rows, quad_cols] = np.arange(quad_rows.size)
    below, right = np.minimum(quad_rows + 1, size - 1), np.minimum(quad_cols + 1, size - 1)
    corner_pixels = np.stack(
        [quad_rows * size + quad_cols, quad_rows * size + right, below * size + quad_cols, below * size + right]
    )
    corners = np.take(logits.reshape(classes, -1), corner_pixels, axis=1).transpose(1, 0, 2)  # [4, K, M]
    bound = np.minimum(np.minimum(corners[0], corners[1]), np.minimum(corners[2], corners[3])).max(axis=0)
    upper = np.maximum(np.maximum(corners[0], corners[1]), np.maximum(corners[2], corners[3]))
    needs_all = np.count_nonzero(upper >= bound, axis=0) > _MAX_CANDIDATES
    candidates = _top_classes(upper, _MAX_CANDIDATES)  # [C, M]; holds every possible winner otherwise
    # One row per mixed quad: the candidates' corner logits then their class ids, gathered per pixel.
    table = np.concatenate(
        [corners[:, candidates, np.arange(quad_rows.size)].reshape(-1, quad_rows.size), candidates.astype(np.float32)]
    )  # [5·C, M]
    quad = quad_id[y0[ys], x0[xs]]
    fy, fx = wy[ys], wx[xs]
    per_pixel = np.take(table, quad, axis=1)  # [5·C, N]
    count = _MAX_CANDIDATES
    winner = _bilinear_argmax(per_pixel[: 4 * count].reshape(4, count, -1), fy, fx)
    result = np.take_along_axis(per_pixel[4 * count :], winner[None].astype(np.intp), axis=0)[0].astype(np.intp)
    full = np.nonzero(needs_all[quad])[0]
    if full.size:
        result[full] = _bilinear_argmax(corners[:, :, quad[full]], fy[full], fx[full])
    labels.ravel()[pixels] = result.astype(np.uint8)  # labels is a fresh contiguous array
    return labels


def _canvas_resampled_argmax(
    logits: np.ndarray, geometry: FrameGeometry, region: tuple[int, int, int, int]
) -> np.ndarray:
    """The same argmax via one exact OpenCV bilinear resize of each class to the whole canvas."""
    left, top, right, _ = geometry.crop_box
    side = right - left
    x0, y0, x1, y1 = region
    rows, cols = slice(y0 - top, y1 - top), slice(x0 - left, x1 - left)
    best = cv2.resize(logits[0], (side, side), interpolation=cv2.INTER_LINEAR)[rows, cols].copy()
    labels = np.zeros(best.shape, dtype=np.uint8)
    for k in range(1, logits.shape[0]):
        resized = cv2.resize(logits[k], (side, side), interpolation=cv2.INTER_LINEAR)[rows, cols]
        np.copyto(labels, np.uint8(k), where=resized > best)
        np.maximum(best, resized, out=best)
    return labels


def _dense_resampled_argmax(logits: np.ndarray, rows: tuple, cols: tuple) -> np.ndarray:
    """The same argmax in numpy, a band of rows at a time (for canvases much larger than the image)."""
    y0, y1, wy = rows
    x0, x1, wx = cols
    labels = np.empty((y0.size, x0.size), dtype=np.uint8)
    band = max(1, _DENSE_BAND_ELEMENTS // (logits.shape[0] * x0.size))
    for start in range(0, y0.size, band):
        rows_here = slice(start, start + band)
        fy = wy[rows_here][None, :, None]
        top, bottom = logits[:, y0[rows_here]], logits[:, y1[rows_here]]
        row_mix = top + fy * (bottom - top)  # [K, band, S]
        left, right = row_mix[:, :, x0], row_mix[:, :, x1]
        labels[rows_here] = _argmax_and_max(left + wx * (right - left))[0]
    return labels


def _warp_to_region(array: np.ndarray, geometry: FrameGeometry, region: tuple[int, int, int, int]) -> np.ndarray:
    """Bilinearly resample a model-size [S, S(, C)] array onto the input pixels of ``region``."""
    left, top, right, _ = geometry.crop_box
    scale = geometry.model_size / (right - left)
    x0, y0, x1, y1 = region
    transform = np.array([[scale, 0.0, (x0 + 0.5 - left) * scale - 0.5], [0.0, scale, (y0 + 0.5 - top) * scale - 0.5]])
    return cv2.warpAffine(
        array,
        transform,
        (x1 - x0, y1 - y0),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )


def _fill_plus_residual(
    prepared: PreparedFrame, predicted_image: np.ndarray, region: tuple[int, int, int, int], blind_mask: np.ndarray
) -> np.ndarray:
    """uint8 ring image of ``region``: the fill at input resolution + the resampled model residual."""
    from model.fill import radial_fill

    geometry = prepared.geometry
    input_rgb = prepared.input_rgb
    left, top, right, _ = geometry.crop_box
    side = right - left
    x0, y0, x1, y1 = region
    rows, cols = slice(y0 - top, y1 - top), slice(x0 - left, x1 - left)
    # The canvas at input resolution, with the rule of the model-size fill: outside the image is blind.
    canvas = np.zeros((side, side, 3), np.float32)
    canvas_blind = np.ones((side, side), np.uint8)
    canvas[rows, cols] = input_rgb[y0:y1, x0:x1] * np.float32(1.0 / 255.0)
    canvas_blind[rows, cols] = blind_mask[y0:y1, x0:x1]
    filled = radial_fill(canvas, canvas_blind)[rows, cols]
    residual = np.ascontiguousarray((predicted_image - prepared.model_input[:3]).transpose(1, 2, 0))
    filled += _warp_to_region(residual, geometry, region)
    return np.rint(np.clip(filled, 0.0, 1.0) * 255.0).astype(np.uint8)


def input_blind_mask(prepared: PreparedFrame) -> np.ndarray:
    """uint8 [H, W], 1 = outside the FoV circle (pixel-centre rule shared with pre-processing), and, for a detected
    circle, the border-dark pixels just inside its rim (``model.fov.border_pixels_inside``)."""
    geometry = prepared.geometry
    width, height = geometry.input_size
    identity = geometry.crop_box == (0, 0, width, height) and width == height == geometry.model_size
    if identity:
        return prepared.blind_mask.astype(np.uint8, copy=True)  # honours a dataset's own mask
    blind = (~inside_circle_mask(geometry.fov_circle, width, height)).astype(np.uint8)
    if geometry.fov_source == "detected" and prepared.input_rgb is not None:
        blind[border_pixels_inside(prepared.input_rgb, geometry.fov_circle)] = 1  # a given circle is the caller's
    return blind


def finish_frame(
    prepared: PreparedFrame,
    predicted_image: np.ndarray,
    logits: np.ndarray,
    policy: BlendPolicy | None = None,
    spare: SpareCores | None = None,
) -> Completion:
    """Raw outputs (image [3, S, S], logits [K, S, S]) → ``Completion`` at the input's geometry.

    ``policy`` (``model.blend``) says how the model's image and the classical fill make the completed
    image; None keeps the model alone inside the canvas and fills the frame beyond it. ``spare``: the
    classical fill (which needs only the input) runs there while this thread resamples the model's outputs.
    """
    policy = policy if policy is not None else BlendPolicy()
    geometry = prepared.geometry
    size = geometry.model_size
    if predicted_image.shape != (3, size, size):
        raise ValueError(f"predicted image must be [3, {size}, {size}], got {predicted_image.shape}")
    if logits.ndim != 3 or logits.shape[1:] != (size, size) or not 1 < logits.shape[0] <= 255:
        raise ValueError(f"logits must be [K, {size}, {size}], got {logits.shape}")
    logits = np.asarray(logits, dtype=np.float32)
    if not np.isfinite(logits).all():  # fp16 overflow upstream must not become NaN metrics downstream
        logits = np.nan_to_num(logits, nan=0.0, posinf=1e4, neginf=-1e4)
    predicted_image = np.nan_to_num(np.asarray(predicted_image, dtype=np.float32), nan=0.0)
    width, height = geometry.input_size
    input_rgb = prepared.input_rgb
    blind_mask = input_blind_mask(prepared)
    if input_rgb is not None:
        filling = beside(spare, frame_fill, input_rgb, blind_mask, *policy.fill_settings())
    x0, y0, x1, y1 = region = _region(geometry)

    model_index, max_logit = _argmax_and_max(logits)
    top_probability = _softmax_max(logits, max_logit)
    left, top, right, _ = geometry.crop_box
    index_region = _resampled_labels(logits, model_index, geometry, region)
    label_map = np.full((height, width), VOID, dtype=np.uint8)
    label_map[y0:y1, x0:x1] = np.where(index_region >= MODEL_VOID_INDEX, VOID, index_region)
    confidence_region = np.clip(_warp_to_region(top_probability, geometry, region), 0.0, 1.0)  # the blend reads it
    confidence = np.zeros((height, width), dtype=np.float32)
    confidence[y0:y1, x0:x1] = confidence_region
    if not policy.void_beyond_fov and logits.shape[0] > NUM_CLASSES:
        _no_void_beyond_fov(logits, max_logit, top_probability, geometry, region, blind_mask, label_map, confidence)
    label_map = labels_beyond_canvas(label_map, region, policy.void_beyond_fov)

    circle = geometry.fov_circle
    # only a calibrated table reads the radius; the model / fill modes are constant weights
    rho = normalised_radius((height, width), circle.cx, circle.cy, circle.r, region) if policy.mode == "blend" else None
    weight = model_weight(policy, confidence_region, rho)  # the softmax max the table was fitted on
    completed = None
    if input_rgb is not None:
        if prepared.fill != "none":
            ring = _fill_plus_residual(prepared, predicted_image, region, blind_mask)
        else:
            image_hwc = np.ascontiguousarray(predicted_image.transpose(1, 2, 0))
            image_hwc = deblock(image_hwc) if policy.deblock else image_hwc
            image_model = np.rint(np.clip(image_hwc, 0.0, 1.0) * 255.0).astype(np.uint8)
            ring = _warp_to_region(np.ascontiguousarray(image_model), geometry, region)
        completed = mix_ring(filling.result(), blind_mask, region, ring, weight)

    sources = source_map(blind_mask, region, weight)
    counts = np.bincount(sources.ravel(), minlength=3) / sources.size
    extras = {
        "blind_fraction": float(counts[SOURCE_MODEL] + counts[SOURCE_FILL]),
        "completed_fraction": float(counts[SOURCE_MODEL] + counts[SOURCE_FILL]),  # every blind pixel gets content
        "uncovered_fraction": 0.0,
        "observed_fraction": float(counts[SOURCE_OBSERVED]),
        "model_fraction": float(counts[SOURCE_MODEL]),
        "fill_fraction": float(counts[SOURCE_FILL]),
        "canvas_left": float(left),
        "canvas_top": float(top),
        "canvas_side": float(right - left),
    }
    return Completion(
        completed_image=completed,
        label_map=label_map,
        confidence=confidence,
        blind_mask=blind_mask,
        fov_circle=geometry.fov_circle,
        fov_source=geometry.fov_source,
        extras=extras,
        source_map=sources,
    )


_IN_FOV, _BEYOND_FOV, _UNCOVERED = 0, 1, 2  # per-pixel region codes of ``summarize``


def _region_codes(completion: Completion) -> np.ndarray:
    """uint8 [H, W]: 0 in the FoV, 1 blind inside the canvas (completed), 2 blind outside it (uncovered)."""
    codes = completion.blind_mask.astype(np.uint8, copy=True)  # 1 = blind
    extras = completion.extras
    if "canvas_side" not in extras:
        return codes
    height, width = codes.shape
    left, top = int(extras["canvas_left"]), int(extras["canvas_top"])
    side = int(extras["canvas_side"])
    x0, y0 = min(max(left, 0), width), min(max(top, 0), height)
    x1, y1 = max(min(left + side, width), x0), max(min(top + side, height), y0)
    # outside the canvas nothing is observed (it holds the whole circle), so those pixels are all uncovered
    codes[:y0] = _UNCOVERED
    codes[y1:] = _UNCOVERED
    codes[y0:y1, :x0] = _UNCOVERED
    codes[y0:y1, x1:] = _UNCOVERED
    return codes


def _class_fractions(histogram: np.ndarray) -> dict[str, float]:
    total = max(float(histogram.sum()), 1.0)
    fractions = {name: float(histogram[i]) / total for i, name in enumerate(CLASS_NAMES)}
    fractions["void"] = float(histogram[NUM_CLASSES:].sum()) / total
    return fractions


def summarize(completion: Completion) -> dict[str, object]:
    """Per-frame metrics: blind fraction, class pixel fractions and mean confidence in / beyond the FoV.

    "Beyond the FoV" means the blind pixels the model completed (inside the canvas); the class fractions
    and confidences leave out the blind pixels outside it, whose labels are the canvas edge's, not the
    model's. Each region is a mask read by OpenCV's masked histogram and mean (no copies of the selected pixels).
    """
    codes = _region_codes(completion)
    labels, confidence = completion.label_map, completion.confidence
    total = codes.size
    in_fov = cv2.compare(codes, _IN_FOV, cv2.CMP_EQ)
    beyond = cv2.compare(codes, _BEYOND_FOV, cv2.CMP_EQ)
    in_fov_pixels, beyond_pixels = cv2.countNonZero(in_fov), cv2.countNonZero(beyond)
    uncovered_pixels = total - in_fov_pixels - beyond_pixels

    def histogram(mask: np.ndarray) -> np.ndarray:
        return cv2.calcHist([labels], [0], mask, [256], [0, 256]).ravel()

    def mean_or_none(mask: np.ndarray, pixels: int) -> float | None:
        return float(cv2.mean(confidence, mask)[0]) if pixels else None

    circle = completion.fov_circle
    blind_fraction = (beyond_pixels + uncovered_pixels) / total
    extras = completion.extras
    # with a classical fill (model.blend) every blind pixel has content; the source fractions say whose
    completed_fraction = extras.get("completed_fraction", beyond_pixels / total)
    return {
        "fov_circle": {"cx": float(circle.cx), "cy": float(circle.cy), "r": float(circle.r)},
        "fov_source": completion.fov_source,
        "blind_fraction": blind_fraction,
        "completed_fraction": completed_fraction,
        "uncovered_fraction": extras.get("uncovered_fraction", uncovered_pixels / total),
        "source_fractions": {
            "observed": extras.get("observed_fraction", in_fov_pixels / total),
            "model": extras.get("model_fraction", beyond_pixels / total),
            "fill": extras.get("fill_fraction", 0.0),
        },
        "class_fractions_in_fov": _class_fractions(histogram(in_fov)),
        "class_fractions_beyond_fov": _class_fractions(histogram(beyond)),
        "mean_confidence_in_fov": mean_or_none(in_fov, in_fov_pixels),
        "mean_confidence_beyond_fov": mean_or_none(beyond, beyond_pixels),
    }
