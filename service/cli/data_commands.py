"""Data commands: ``synth``, ``derive``, ``synthstreet-bf``, ``texture-bf``, ``realphoto-set`` and ``evaluate``."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from service.cli import CommandError


def register(subparsers: argparse._SubParsersAction) -> None:
    _register_synth(subparsers)
    _register_derive(subparsers)
    _register_synthstreet_bf(subparsers)
    _register_texture_bf(subparsers)
    _register_realphoto_set(subparsers)
    _register_evaluate(subparsers)


def _workers_default() -> int:
    from model.data.parallel import default_workers

    return default_workers()


def _add_distortion_arguments(parser: argparse.ArgumentParser) -> None:
    from model.data.distortion import DEFAULT_FOV_FILL, DEFAULT_K, DEFAULT_SIZE

    parser.add_argument("--size", type=int, default=DEFAULT_SIZE, help="side of the square output (px)")
    for index, value in enumerate(DEFAULT_K, start=1):
        parser.add_argument(f"--k{index}", type=float, default=value, help=f"radial coefficient k{index}")
    parser.add_argument(
        "--fov-fill", type=float, default=DEFAULT_FOV_FILL,
        help="fraction of the source's half short side the FoV rim reaches",
    )  # fmt: skip
    parser.add_argument("--interpolation", choices=("bilinear", "bicubic"), default="bilinear")


def _distortion_from(args: argparse.Namespace):
    from model.data.distortion import FisheyeDistortion

    return FisheyeDistortion(
        k1=args.k1, k2=args.k2, k3=args.k3, k4=args.k4, size=args.size, fov_fill=args.fov_fill,
        interpolation=args.interpolation,
    )  # fmt: skip


# --- synth ---------------------------------------------------------------------------------------
def _register_synth(subparsers: argparse._SubParsersAction) -> None:
    from model.data.synthstreet import DEFAULT_HEIGHT, DEFAULT_WIDTH

    parser = subparsers.add_parser(
        "synth",
        help="generate SynthStreet perspective scenes in the Cityscapes layout",
        description="Render N procedural street scenes (sample k uses seed S+k) with pixel-exact "
        "Cityscapes labels into OUT/leftImg8bit and OUT/gtFine. Finished samples are skipped.",
    )
    parser.add_argument("out", type=Path)
    parser.add_argument("--count", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--split", default="train")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: CPU cores, max 8)")
    parser.add_argument("--width", type=int, default=DEFAULT_WIDTH)
    parser.add_argument("--height", type=int, default=DEFAULT_HEIGHT)
    parser.set_defaults(handler=_synth)


def _synth(args: argparse.Namespace) -> int:
    from model.data.synthesize import synthesize

    workers = args.workers or _workers_default()
    started = time.perf_counter()
    record = synthesize(args.out, args.count, args.seed, args.split, workers, args.width, args.height)
    elapsed = time.perf_counter() - started
    rate = record["written"] / elapsed * 60 if elapsed > 0 else 0.0  # type: ignore[operator]
    print(
        f"synth: {record['written']} written, {record['skipped']} already there, {args.split} seeds "
        f"{args.seed}..{args.seed + args.count - 1} → {args.out} ({elapsed:.1f} s, {rate:.0f} samples/min, "
        f"{workers} workers)"
    )
    return 0


# --- derive --------------------------------------------------------------------------------------
def _register_derive(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "derive",
        help="derive a beyond-FoV fisheye set (Cityscapes-BF, KITTI360-BF, ...) from a perspective dataset",
        description="Apply the paper's 4th-order radial distortion to every image/label pair of SRC and "
        "write OUT/<split>/<city>/<stem>_{leftImg8bit,gtFine_labelTrainIds,mask}.png plus OUT/manifest.json. "
        "Resumable: finished samples are kept.",
    )
    parser.add_argument("src", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--layout", choices=("cityscapes", "kitti360", "folder"), default="cityscapes")
    parser.add_argument("--splits", default=None, help="comma-separated splits (default: train,val / all)")
    parser.add_argument("--every", type=int, default=1, help="keep every N-th pair (KITTI-360: 5 ≈ the paper)")
    parser.add_argument("--limit", type=int, default=None, help="derive at most N pairs")
    parser.add_argument(
        "--label-format", choices=("trainIds", "labelIds"), default="trainIds",
        help="what the folder layout's label PNGs hold",
    )  # fmt: skip
    parser.add_argument("--workers", type=int, default=None, help="processes (default: CPU cores, max 8)")
    parser.add_argument(
        "--lens-seed", type=int, default=None,
        help="give every sample its own seeded lens (k1..k4, circle radius and centre, clipped circles)",
    )  # fmt: skip
    parser.add_argument("--lens-geometry", choices=("frame", "canvas"), default="frame")
    parser.add_argument("--variants", type=int, default=1, help="with --lens-seed: lens draws per source image")
    _add_distortion_arguments(parser)
    parser.set_defaults(handler=_derive)


def _derive(args: argparse.Namespace) -> int:
    from model.data.derive import derive

    workers = args.workers or _workers_default()
    splits = tuple(s for s in args.splits.split(",") if s) if args.splits else None
    started = time.perf_counter()
    lens = None
    if args.lens_seed is not None:
        from model.data.lens import LensVariation

        lens = LensVariation(seed=args.lens_seed, geometry=args.lens_geometry)
    manifest = derive(
        args.src, args.out, args.layout, _distortion_from(args), workers, splits=splits, every=args.every,
        limit=args.limit, label_format=args.label_format, lens=lens, variants=args.variants,
    )  # fmt: skip
    counts = ", ".join(f"{name} {s['count']}" for name, s in manifest["splits"].items())  # type: ignore[union-attr]
    print(f"derive: {counts} → {args.out} ({time.perf_counter() - started:.1f} s)")
    return 0


# --- synthstreet-bf ------------------------------------------------------------------------------
def _register_synthstreet_bf(subparsers: argparse._SubParsersAction) -> None:
    from model.data.synthstreet import TRAIN_SEED, VAL_COUNT, VAL_SEED

    parser = subparsers.add_parser(
        "synthstreet-bf",
        help="generate and derive the fixed SynthStreet-BF train and val splits in one command",
        description=f"Render train (seeds {TRAIN_SEED}+k) and val (seeds {VAL_SEED}+k) scenes and derive "
        "them into OUT/train and OUT/val (byte-identical to `synth` into OUT/source followed by `derive`; "
        "--keep-source does exactly that). Resumable.",
    )
    parser.add_argument("out", type=Path)
    parser.add_argument("--train", type=int, default=4000, help="train samples")
    parser.add_argument("--val", type=int, default=VAL_COUNT, help="val samples")
    parser.add_argument("--calib", type=int, default=0, help="calib samples (seeds 2000000+k), for calibrate-blend")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--keep-source", action="store_true", help="keep the perspective scenes in OUT/source")
    parser.add_argument(
        "--randomise", action="store_true",
        help="domain randomisation: natural-image textures, camera photometry and a per-sample lens "
        "(k1..k4, FoV fill, clipped bands); the scenes and labels stay those of the seeds",
    )  # fmt: skip
    _add_distortion_arguments(parser)
    parser.set_defaults(handler=_synthstreet_bf)


def _synthstreet_bf(args: argparse.Namespace) -> int:
    from model.data.derive import derive
    from model.data.synthesize import source_record, synthesize, synthesize_derived
    from model.data.synthstreet import CALIB_SEED, DEFAULT_HEIGHT, DEFAULT_WIDTH, TRAIN_SEED, VAL_SEED

    if min(args.train, args.val, args.calib) < 0 or args.train + args.val + args.calib == 0:
        raise CommandError("--train, --val and --calib must be non-negative and not all 0")
    workers = args.workers or _workers_default()
    splits = (("train", args.train, TRAIN_SEED), ("val", args.val, VAL_SEED), ("calib", args.calib, CALIB_SEED))
    runs = [(split, n, seed) for split, n, seed in splits if n]
    distortion = _distortion_from(args)
    started = time.perf_counter()
    randomisation = lens = None
    if args.randomise:
        from model.data.lens import LensVariation
        from model.data.synthstreet import DomainRandomisation

        if args.keep_source:
            raise CommandError("--randomise renders and derives in one pass; drop --keep-source")
        randomisation, lens = DomainRandomisation(), LensVariation(seed=0, geometry="canvas", fov_fill=(0.7, 1.0))
    if args.keep_source:
        source = args.out / "source"
        for split, count, seed in runs:
            synthesize(source, count, seed, split, workers)
        record = source_record(source, runs, DEFAULT_WIDTH, DEFAULT_HEIGHT)
        splits = tuple(split for split, _, _ in runs)
        manifest = derive(source, args.out, "cityscapes", distortion, workers, splits=splits, source_record=record)
    else:
        manifest = synthesize_derived(args.out, runs, distortion, workers, randomisation=randomisation, lens=lens)
    elapsed = time.perf_counter() - started
    counts = ", ".join(f"{name} {s['count']}" for name, s in manifest["splits"].items())  # type: ignore[union-attr]
    total = sum(n for _, n, _ in runs)
    print(
        f"synthstreet-bf: {counts} → {args.out} in {elapsed:.1f} s ({total / max(elapsed, 1e-9) * 60:.0f} "
        f"samples/min incl. resumed ones, {workers} workers)"
    )
    return 0


# --- texture-bf ----------------------------------------------------------------------------------
def _register_texture_bf(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "texture-bf",
        help="generate the label-free training stream (dead leaves, 1/f noise) as image-only fisheye frames",
        description="Render COUNT procedural images with natural-image statistics (sample k uses seed S+k), "
        "randomise their photometry and derive them with a per-sample lens into OUT/<split>. Image-only: "
        "for the image-completion losses (data.unlabelled_root in a training config). Resumable.",
    )
    parser.add_argument("out", type=Path)
    parser.add_argument("--count", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--split", default="train")
    parser.add_argument("--workers", type=int, default=None)
    _add_distortion_arguments(parser)
    parser.set_defaults(handler=_texture_bf)


def _texture_bf(args: argparse.Namespace) -> int:
    from model.data.texture_stream import texture_derived

    workers = args.workers or _workers_default()
    started = time.perf_counter()
    manifest = texture_derived(args.out, args.count, args.seed, args.split, _distortion_from(args), workers=workers)
    print(f"texture-bf: {manifest['count']} frames → {args.out} ({time.perf_counter() - started:.1f} s)")
    return 0


# --- realphoto-set -------------------------------------------------------------------------------
def _register_realphoto_set(subparsers: argparse._SubParsersAction) -> None:
    from model.data.realphoto import DEFAULT_SEED, DEFAULT_VARIANTS, SPLIT

    parser = subparsers.add_parser(
        "realphoto-set",
        help="derive the real-photograph evaluation set from scikit-image's colour photographs",
        description="Write every colour photograph of skimage.data to OUT/source/images and derive it "
        f"(image-only, --layout folder) with seeded lens draws into OUT/{SPLIT}. For evaluation only: "
        f"`fishdreamer evaluate --data OUT --split {SPLIT} ...`. Never train or tune on it.",
    )
    parser.add_argument("out", type=Path)
    parser.add_argument("--variants", type=int, default=DEFAULT_VARIANTS, help="lens draws per photograph")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help="lens seed")
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--workers", type=int, default=None)
    parser.set_defaults(handler=_realphoto_set)


def _realphoto_set(args: argparse.Namespace) -> int:
    from model.data.realphoto import build_realphoto_set

    started = time.perf_counter()
    manifest = build_realphoto_set(args.out, args.variants, args.seed, args.size, args.workers or 1)
    print(f"realphoto-set: {manifest['count']} frames → {args.out} ({time.perf_counter() - started:.1f} s)")
    return 0


# --- evaluate ------------------------------------------------------------------------------------
def _register_evaluate(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "evaluate",
        help="evaluate a model or a classical baseline on a derived set (PSNR, SSIM, FID, mIoU)",
        description="Feed each derived sample with its blind area zeroed, compare the completion with the "
        "complete fisheye image and labels, print the paper's Table 2 columns plus beyond-FoV metrics.",
    )
    parser.add_argument("--data", type=Path, required=True, help="a derived set (has manifest.json)")
    parser.add_argument("--split", default="val")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--weights", type=Path, help="a weights directory (model.safetensors + config.json)")
    source.add_argument("--default-weights", action="store_true", help="the embedded default weights")
    source.add_argument("--baseline", help="telea | navier-stokes | radial [+ring-majority|+polar-majority], …")
    parser.add_argument("--table", type=Path, default=None, help="fitted ring table JSON for the seg baseline")
    parser.add_argument("--fid-weights", type=Path, default=None, help="TorchScript Inception feature extractor")
    parser.add_argument(
        "--feature-distance", action="store_true",
        help="also score the blind area's feature distance (ImageNet EfficientNet-Lite0, LPIPS' form; lower is better)",
    )  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument(
        "--outputs", type=Path, default=None,
        help="write each completion (<name>_completed.png) and label map (<name>_label.png) here",
    )  # fmt: skip
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N")
    parser.add_argument("--runtime", default="torch", choices=("torch", "onnxruntime"))
    parser.add_argument("--precision", default="fp32", choices=("fp32", "bf16", "fp16"))
    parser.add_argument(
        "--blend", default=None, choices=("blend", "model", "fill"),
        help="how the completed image mixes model and classical fill (model.blend); default: as served",
    )  # fmt: skip
    parser.set_defaults(handler=_evaluate)


def _evaluate(args: argparse.Namespace) -> int:
    from model.evaluate import evaluate_baseline, evaluate_predictor, format_table

    if args.limit is not None and args.limit < 1:
        raise CommandError("--limit must be at least 1")
    if args.baseline:
        result = evaluate_baseline(
            args.data, args.baseline, split=args.split, table_path=args.table, limit=args.limit,
            fid_weights=args.fid_weights, device=args.device, outputs=args.outputs,
            feature_distance=args.feature_distance,
        )  # fmt: skip
    else:
        result = evaluate_predictor(
            args.data, weights=None if args.default_weights else args.weights, split=args.split, limit=args.limit,
            batch_size=args.batch_size, device=args.device, runtime=args.runtime, precision=args.precision,
            fid_weights=args.fid_weights, outputs=args.outputs, blend=args.blend,
            feature_distance=args.feature_distance,
        )  # fmt: skip
    print(format_table([result]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}", file=sys.stderr)
    return 0
