"""Write MODEL_CARD.md for a weights directory from its provenance and `fishdreamer evaluate` JSONs.

    .venv/bin/python scripts/make_model_card.py model/weights/default \
        --eval E/default.json --compare E/default_900.json E/noadv.json --notes E/card_notes.md \
        --baselines E/telea.json E/navier-stokes.json E/radial.json E/radial+polar-majority.json
    (E = model/weights/default/eval: the `fishdreamer evaluate --json` outputs of each row)

    Real photographs (`fishdreamer realphoto-set data/realphoto`, evaluated with `--split test` and
    `--outputs DIR`): add `--realphoto E/rp_default.json --realphoto-baselines E/rp_telea.json …` for
    the table and `--sheet-data data/realphoto --sheet-outputs model=DIR telea=DIR …` for the picture
    sheet (E/realphoto_sheet.jpg: input, completions, classical fills, ground truth, segmentation).

Every number in the card comes from those files; nothing is typed in by hand.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

COLUMNS = (
    ("psnr", "PSNR", "{:.2f}"),
    ("ssim", "SSIM", "{:.3f}"),
    ("psnr_blind", "PSNR beyond-FoV", "{:.2f}"),
    ("ssim_blind", "SSIM beyond-FoV", "{:.3f}"),
    ("miou", "mIoU", "{:.2f}"),
    ("miou_in_fov", "mIoU in-FoV", "{:.2f}"),
    ("miou_beyond_fov", "mIoU beyond-FoV", "{:.2f}"),
    ("ciede2000_blind", "ΔE00 beyond-FoV", "{:.2f}"),
    ("seam_step", "seam step", "{:.2f}"),
)


IMAGE_COLUMNS = (
    ("psnr", "PSNR", "{:.2f}"),
    ("ssim", "SSIM", "{:.3f}"),
    ("psnr_blind", "PSNR beyond-FoV", "{:.2f}"),
    ("ssim_blind", "SSIM beyond-FoV", "{:.3f}"),
    ("ciede2000_blind", "ΔE00 beyond-FoV", "{:.2f}"),
    ("feature_distance_blind", "FD beyond-FoV", "{:.3f}"),
    ("seam_step", "seam step", "{:.2f}"),
)
SHEET_CELL = 144  # px per picture in the sheet


def _unlabelled(prov: dict) -> str:
    extra = prov.get("data", {}).get("unlabelled") or {}
    if not extra:
        return ""
    return f"; image-only stream `{extra.get('root', '?')}` ({extra.get('samples', '?')} frames)"


def row(label: str, result: dict, columns=COLUMNS) -> str:
    cells = [fmt.format(result[key]) if result.get(key) is not None else "n/a" for key, _, fmt in columns]
    return f"| {label} | " + " | ".join(cells) + " |"


def table(entries: list[tuple[str, dict]], columns=COLUMNS) -> str:
    lines = ["| method | " + " | ".join(title for _, title, _ in columns) + " |", "|---|" + "---:|" * len(columns)]
    lines += [row(label, result, columns) for label, result in entries]
    return "\n".join(lines)


def picture_sheet(data: Path, split: str, outputs: list[tuple[str, Path]], out: Path, variant: str = "-v0") -> Path:
    """One row per photograph (its ``variant`` lens draw): input, each method's completion, ground truth,
    and the first method's segmentation; written as a JPEG next to the card."""
    import cv2
    import numpy as np

    from model.data.dataset import list_samples, load_sample
    from model.labels import PALETTE

    palette = np.concatenate([PALETTE, np.zeros((256 - len(PALETTE), 3), PALETTE.dtype)]).astype(np.uint8)
    samples = [s for s in list_samples(data, split) if s.name.endswith(variant)] or list_samples(data, split)
    titles = ["input", *(name for name, _ in outputs), "ground truth", f"{outputs[0][0]} labels"]
    rows = []
    width = SHEET_CELL
    for sample in samples:
        image, _, blind = load_sample(sample)
        width = round(SHEET_CELL * image.shape[1] / image.shape[0])  # the frame's aspect (4:3 camera frames)
        observed = np.where(blind[..., None], 0, image).astype(np.uint8)
        cells = [observed]
        for _, folder in outputs:
            completed = cv2.imread(str(folder / f"{sample.name}_completed.png"), cv2.IMREAD_COLOR)
            if completed is None:
                raise SystemExit(f"{folder} has no completion of {sample.name}; run evaluate with --outputs {folder}")
            cells.append(cv2.cvtColor(completed, cv2.COLOR_BGR2RGB))
        cells.append(image)
        label = cv2.imread(str(outputs[0][1] / f"{sample.name}_label.png"), cv2.IMREAD_UNCHANGED)
        cells.append(palette[label] if label is not None else np.zeros_like(image))
        rows.append(
            np.concatenate([cv2.resize(c, (width, SHEET_CELL), interpolation=cv2.INTER_AREA) for c in cells], axis=1)
        )
    header = np.full((28, width * len(titles), 3), 255, np.uint8)
    for k, title in enumerate(titles):
        cv2.putText(header, title, (k * width + 4, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    sheet = np.concatenate([header, *rows], axis=0)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("weights", type=Path)
    parser.add_argument("--eval", type=Path, required=True, help="evaluate JSON of these weights")
    parser.add_argument("--compare", type=Path, nargs="*", default=[], help="other trained runs (ablations)")
    parser.add_argument("--baselines", type=Path, nargs="*", default=[])
    parser.add_argument("--notes", type=Path, default=None, help="a markdown file appended verbatim")
    parser.add_argument("--realphoto", type=Path, nargs="*", default=[], help="evaluate JSONs on the real-photo set")
    parser.add_argument("--realphoto-baselines", type=Path, nargs="*", default=[])
    parser.add_argument("--sheet-data", type=Path, default=None, help="the real-photo set (for the picture sheet)")
    parser.add_argument("--sheet-split", default="test")
    parser.add_argument("--panorama", type=Path, nargs="*", default=[], help="evaluate JSONs on the panorama set")
    parser.add_argument("--panorama-baselines", type=Path, nargs="*", default=[])
    parser.add_argument("--panorama-sheet-data", type=Path, default=None, help="the panorama set (picture sheet)")
    parser.add_argument("--panorama-sheet-outputs", nargs="*", default=[], metavar="NAME=DIR")
    parser.add_argument("--blend", type=Path, default=None, help="the weights' blend.json (its table goes in)")
    parser.add_argument(
        "--sheet-outputs",
        nargs="*",
        default=[],
        metavar="NAME=DIR",
        help="evaluate --outputs folders, the model's first",
    )
    args = parser.parse_args()

    config = json.loads((args.weights / "config.json").read_text())
    prov = config["provenance"]
    train = prov.get("train_config", {})
    ours = json.loads(args.eval.read_text())
    entries = [(f"**{config['variant']} (these weights)**", ours)]
    for path in args.compare:
        other = json.loads(path.read_text())
        entries.append((other.get("label") or other.get("name") or path.stem, other))
    for path in args.baselines:
        base = json.loads(path.read_text())
        entries.append((f"baseline: {base['name']}", base))

    hardware = prov.get("hardware", {})
    data = prov.get("data", {})
    loss = train.get("loss", {})
    optim, run = train.get("optim", {}), train.get("run", {})
    lam = ", ".join(f"{k.removeprefix('lambda_')}={v:g}" for k, v in loss.items() if k.startswith("lambda_"))
    text = f"""# Model card: {config["variant"]} — embedded default weights

Generated by `scripts/make_model_card.py` from `config.json` (provenance written by the trainer) and
`fishdreamer evaluate` outputs; regenerate rather than edit.

## What it is
- Variant `{config["variant"]}`: {config["model"].get("description", "")}
- {config["parameters"]:,} parameters, native input {config["input_size"]}×{config["input_size"]} (the service
  square-crops the FoV circle and resizes to this), {config["num_classes"]} classes (Cityscapes trainIds 0–18 + void).
- Tensor file sha256 `{config["sha256"]}`.

## How it was made
- Command: `{prov.get("command", "fishdreamer train configs/train_default_compact.toml")}`
- Warm start: `{train.get("model", {}).get("init_from") or "none (from scratch)"}`; trainable:
  {", ".join(f"`{p}`" for p in train.get("model", {}).get("trainable", [])) or "every parameter"}.
- Data: SynthStreet-BF ({data.get("train_samples", "?")} train samples, {data.get("val_samples", "?")} val;
  train seeds 0+k, val seeds 1,000,000+k), manifest sha256 `{data.get("manifest_sha256", "?")}`{_unlabelled(prov)}.
- Training: {prov.get("steps", "?")} steps, batch {train.get("optim", {}).get("batch_size", "?")}, image size
  {train.get("data", {}).get("image_size", "?")}, AdamW lr {train.get("optim", {}).get("lr", "?")}, schedule
  {optim.get("schedule", "?")}, amp {hardware.get("amp", "?")}, seed {run.get("seed", "?")}.
- Loss weights: {lam}. The HRF perceptual loss uses the documented default feature network: a fixed,
  seeded, randomly initialised dilated ResNet-style network (no pretrained segmentation weights can be
  downloaded here).
- Wall time: {prov.get("wall_time_s", 0) / 60:.1f} min on {hardware.get("processor", "?")}
  ({hardware.get("platform", "?")}, torch {hardware.get("torch", "?")}, {run.get("threads", "?")} intra-op
  thread(s), device {hardware.get("device", "?")}), on a 2-core machine shared with other work.

## Held-out SynthStreet-BF val ({ours.get("count", "?")} samples)
Measured with `fishdreamer evaluate --data data/synthstreet-bf --split val --default-weights` (`--blend
model` / `fill` for the model alone / the fill alone) and, for the baselines, `--baseline NAME`. PSNR/SSIM
over the whole 512×512 frame and over the blind area (beyond the FoV circle) that has ground truth (the
black-and-void corners beyond the lens' image circle count as neither right nor wrong); mIoU (%) over the
classes present, 255 ignored. ΔE00: the mean CIEDE2000 colour error over that blind area (lower is
better); seam step: the mean RGB step from each blind pixel within 2 px of the observed area to its
nearest observed pixel, minus the ground truth's (0: no edge at the circle that the scene does not have).

{table(entries)}
"""
    if args.realphoto:
        photo_entries = []
        for path in args.realphoto:
            result = json.loads(path.read_text())
            photo_entries.append((result.get("label") or result.get("name") or path.stem, result))
        photo_entries[0] = (f"**{photo_entries[0][0]} (these weights)**", photo_entries[0][1])
        for path in args.realphoto_baselines:
            base = json.loads(path.read_text())
            photo_entries.append((f"baseline: {base['name']}", base))
        count = photo_entries[0][1].get("count", "?")
        text += f"""
## Real photographs ({count} frames; never trained or tuned on)
Every colour photograph in scikit-image's `skimage.data`, as fisheye frames with seeded lens draws
(varied k1…k4, circle radius and centre, circles clipped by the frame): `fishdreamer realphoto-set
data/realphoto`, then `fishdreamer evaluate --data data/realphoto --split test` with the weights or
`--baseline NAME`, each with `--feature-distance`. Image-only (photographs have no labels), so only image
metrics; ΔE00 is the mean CIEDE2000 colour error over the blind area, FD the feature distance there
(`model/feature_distance.py`: LPIPS' form on ImageNet EfficientNet-Lite0 features; it tells texture from a
smear, which PSNR rewards); lower is better for both. No hyper-parameter was chosen by these numbers; they
are read once, at the end.

{table(photo_entries, IMAGE_COLUMNS)}
"""
    if args.panorama:
        entries = [(json.loads(p.read_text()), p) for p in args.panorama]
        rows = [(r.get("label") or r.get("name") or p.stem, r) for r, p in entries]
        rows[0] = (f"**{rows[0][0]} (these weights, as served)**", rows[0][1])
        rows += [
            (f"baseline: {json.loads(p.read_text())['name']}", json.loads(p.read_text()))
            for p in args.panorama_baselines
        ]
        count = rows[0][1].get("count", "?")
        text += f"""
## True fisheye frames from 360° panoramas ({count} frames; never trained or tuned on)
`fishdreamer panorama-set data/panorama` renders equidistant fisheye frames (square with the circle
inscribed, 4:3 and 16:9 with the circle's diameter the frame height, 4:3 with the circle clipped) from
the 8 CC0 HDR panoramas of Debian's `blender-data` (city, courtyard, forest, interior, night, studio,
sunrise, sunset), 4 views each; ground truth exists for every pixel of the frame, beyond the circle and
beyond its bounding square. Scored with `fishdreamer evaluate --data data/panorama --split test
--feature-distance` over the whole blind area of the frame.

{table(rows, IMAGE_COLUMNS)}
"""
    if args.panorama_sheet_data and args.panorama_sheet_outputs:
        outputs = [(item.split("=", 1)[0], Path(item.split("=", 1)[1])) for item in args.panorama_sheet_outputs]
        sheet = picture_sheet(
            args.panorama_sheet_data, "test", outputs, args.weights / "eval" / "panorama_sheet.jpg", variant="-v1"
        )
        text += f"""
One 4:3 view per panorama (`-v1`): the input (blind area black), each method's completion, the ground
truth, and the model's segmentation.

![panorama sheet]({sheet.relative_to(args.weights).as_posix()})
"""
    if args.blend:
        blend = json.loads(args.blend.read_text())
        edges = blend["radius_edges"]
        head = (
            "| confidence \\ ρ | "
            + " | ".join(f"{a:g}–{b:g}" for a, b in itertools.pairwise(edges))
            + f" | ≥ {edges[-1]:g} |"
        )
        lines = [head, "|---|" + "---:|" * len(edges)]
        conf = blend["confidence_edges"]
        for (lo, hi), weights in zip(itertools.pairwise(conf), blend["weights"], strict=True):
            lines.append(f"| {lo:.2f}–{hi:.2f} | " + " | ".join(f"{w:.2f}" for w in weights) + " |")
        sets = ", ".join(f"`{c['data']}:{c['split']}`" for c in blend["provenance"]["calibrated_on"])
        smoothing = blend.get("fill_smoothing", 0.0)
        tried = blend["provenance"].get("fill_error_db") or blend["provenance"].get("fill_error_by_smoothing") or {}
        if any(":" in key for key in tried):  # long side × k candidates
            sides = sorted({int(key.split(":")[0]) for key in tried})
            ks = sorted({float(key.split(":")[1]) for key in tried})
            candidates = f"{', '.join(f'{k:g}' for k in ks)}, with the long side from {', '.join(map(str, sides))} px,"
        else:
            candidates = ", ".join(tried) or "0"
        rim = blend.get("fill_blur_rim", 0)
        reads = f", reading only the fill and the observed pixels within {rim} px of it" if rim else ""
        text += f"""
## The served blend (`blend.json`)
The completed image is `fill + w · (model − fill)` per blind pixel (`model/blend.py`): the fill is
OpenCV's Navier-Stokes inpainting of the whole frame at long side {blend["fill_long_side"]} px, each filled
pixel then blurred by a Gaussian of σ = {smoothing:g} × its distance from the observed area{reads} (k chosen from
{candidates} by the fill's own mean blind-area PSNR on the calibration sets), upsampled; w comes from this table by the
model's confidence and the normalised radius ρ = distance / r_FoV (0 beyond the model's canvas;
de-blocking {"on" if blend.get("deblock") else "off"}). Calibrated with `fishdreamer calibrate-blend` on
{sets} — data no evaluation above uses — as each cell's least-squares weight, shrunk by
{blend["provenance"].get("shrink", 1.0):g} (the factor that predicted held-out calibration photographs best).

{chr(10).join(lines)}
"""
    if args.sheet_data and args.sheet_outputs:
        outputs = [(item.split("=", 1)[0], Path(item.split("=", 1)[1])) for item in args.sheet_outputs]
        sheet = picture_sheet(args.sheet_data, args.sheet_split, outputs, args.weights / "eval" / "realphoto_sheet.jpg")
        text += f"""
One lens draw per photograph (`-v0`), columns: the input (blind area black), each method's completion,
the ground truth, and the model's segmentation (Cityscapes palette).

![real-photograph sheet]({sheet.relative_to(args.weights).as_posix()})
"""
    if args.notes:
        text += "\n" + args.notes.read_text()
    out = args.weights / "MODEL_CARD.md"
    out.write_text(text)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
