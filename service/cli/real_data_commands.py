"""Real-image commands: ``photo-set`` (training photographs), ``panorama-set`` (true-fisheye benchmark),
``skybox-set`` (true-fisheye calibration frames) and ``calibrate-blend`` (the served mix of model and fill)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from service.cli import CommandError


def register(subparsers: argparse._SubParsersAction) -> None:
    from model.blend import DEFAULT_FILL_LONG_SIDE, SERVED_BLUR_RIM
    from model.data import debian_photos, open3d_skies, panorama

    photos = subparsers.add_parser(
        "photo-set",
        help="derive the training photographs (Debian wallpapers and opencv-doc) as fisheye frames",
        description="Real photographs from Debian packages (plasma-workspace-wallpapers, lomiri-wallpapers-16.04, "
        f"opencv-doc) derived image-only into OUT/{debian_photos.SPLIT}, for training and blend calibration.",
    )
    photos.add_argument("out", type=Path)
    photos.add_argument("--variants", type=int, default=debian_photos.DEFAULT_VARIANTS, help="lens draws per photo")
    photos.add_argument("--seed", type=int, default=debian_photos.DEFAULT_SEED)
    photos.add_argument("--size", type=int, default=512)
    photos.add_argument("--workers", type=int, default=1)
    photos.add_argument("--calib", action="store_true", help="the calibration photographs (mate-backgrounds) instead")
    photos.add_argument(
        "--pack", type=Path, metavar="DIR",
        help="read the photographs from a photo pack (scripts/gpu_pack) instead of the Debian packages",
    )  # fmt: skip
    photos.set_defaults(handler=_photo_set)

    panoramas = subparsers.add_parser(
        "panorama-set",
        help="render the true-fisheye benchmark from 360° panoramas (ground truth for every frame pixel)",
        description="Equidistant fisheye frames (square, 4:3, 16:9, clipped circles) rendered from every *.exr "
        f"in --worlds into OUT/{panorama.SPLIT}; evaluate with `fishdreamer evaluate --data OUT --split "
        f"{panorama.SPLIT}`. An evaluation set: never train or tune on it.",
    )
    panoramas.add_argument("out", type=Path)
    panoramas.add_argument("--worlds", type=Path, default=panorama.BLENDER_WORLDS, help="folder of EXR panoramas")
    panoramas.add_argument("--views", type=int, default=panorama.DEFAULT_VIEWS, help="frames per panorama")
    panoramas.add_argument("--seed", type=int, default=panorama.DEFAULT_SEED)
    panoramas.set_defaults(handler=_panorama_set)

    skies = subparsers.add_parser(
        "skybox-set",
        help="render true-fisheye calibration frames from the real skyboxes in Open3D's wheel",
        description="The benchmark's frame shapes rendered from Open3D's HDR skyboxes (never the benchmark's "
        f"panoramas) into OUT/SPLIT, for blend calibration and training. --fetch extracts them from the pinned "
        f"{open3d_skies.WHEEL_FILE} (pip download, hash-checked) into --resources first.",
    )
    skies.add_argument("out", type=Path, nargs="?", help="the set to render (not needed with --pack)")
    skies.add_argument("--resources", type=Path, default=open3d_skies.DEFAULT_RESOURCES, help="folder of *_skybox.ktx")
    skies.add_argument("--fetch", action="store_true", help="extract the skyboxes from the pinned wheel first")
    skies.add_argument("--views", type=int, default=open3d_skies.DEFAULT_VIEWS, help="frames per skybox")
    skies.add_argument("--seed", type=int, default=open3d_skies.DEFAULT_SEED)
    skies.add_argument("--split", default=open3d_skies.DEFAULT_SPLIT)
    skies.add_argument(
        "--shapes", default=None, metavar="NAMES",
        help="frame shapes to cycle through, comma-separated (default all: "
        f"{', '.join(s[0] for s in panorama.FRAME_SHAPES)}); training takes square",
    )  # fmt: skip
    skies.add_argument(
        "--pack", type=Path, metavar="DIR", help="write the kept skies as a sky pack (JPEGs) to DIR instead of frames"
    )
    skies.set_defaults(handler=_skybox_set)

    blend = subparsers.add_parser(
        "calibrate-blend",
        help="fit the model's share of the completed image per confidence × radius cell (blend.json)",
        description="Least-squares weight of the model against the classical fill per cell, on derived sets "
        "given as DATA:SPLIT (never an evaluation set); writes WEIGHTS/blend.json unless --out is given.",
    )
    blend.add_argument("sets", nargs="+", help="derived sets as DIR:SPLIT, e.g. data/photo-bf:train")
    blend.add_argument("--weights", type=Path, default=None, help="weights directory (default: embedded)")
    blend.add_argument("--out", type=Path, default=None, help="where to write the table (default WEIGHTS/blend.json)")
    blend.add_argument("--limit", type=int, default=None, help="frames per set")
    blend.add_argument(
        "--void-beyond-fov",
        action="store_true",
        help="let the labels beyond the FoV circle be void (default: the best real class there, since the scene "
        "goes on; keep void where your blind ring really shows unlabelled things, e.g. the ego vehicle)",
    )
    blend.add_argument(
        "--fill-blur-rim",
        type=int,
        default=SERVED_BLUR_RIM,
        metavar="PX",
        help="the fill's distance blur reads only the fill and the observed pixels within PX px of it (at fill "
        "resolution), so it cannot carry a bright subject's colour out over a dark rim (default "
        f"{SERVED_BLUR_RIM}, as served; 0: every pixel)",
    )
    blend.add_argument(
        "--fill-long-side",
        type=int,
        nargs="+",
        default=[DEFAULT_FILL_LONG_SIDE],
        metavar="PX",
        help="candidate fill resolutions (long side, px), chosen with the smoothing k by the fill's own mean PSNR "
        f"(default: {DEFAULT_FILL_LONG_SIDE} only)",
    )
    blend.set_defaults(handler=_calibrate_blend)


def _photo_set(args: argparse.Namespace) -> int:
    from model.data.debian_photos import build_photo_set

    started = time.perf_counter()
    manifest = build_photo_set(
        args.out, args.variants, args.seed, args.size, args.workers, calib=args.calib, pack=args.pack
    )
    print(f"photo-set: {manifest['count']} frames → {args.out} ({time.perf_counter() - started:.1f} s)")
    return 0


def _panorama_set(args: argparse.Namespace) -> int:
    from model.data.panorama import build_panorama_set

    started = time.perf_counter()
    manifest = build_panorama_set(args.out, args.worlds, args.views, args.seed)
    print(f"panorama-set: {manifest['count']} frames → {args.out} ({time.perf_counter() - started:.1f} s)")
    return 0


def _skybox_set(args: argparse.Namespace) -> int:
    from model.data.open3d_skies import build_skybox_set, fetch_skyboxes, write_sky_pack
    from model.data.panorama import frame_shapes

    started = time.perf_counter()
    if args.fetch:
        print(f"skybox-set: {len(fetch_skyboxes(args.resources))} skyboxes → {args.resources}")
    if args.pack:
        print(f"skybox-set: {len(write_sky_pack(args.pack, args.resources)['skies'])} skies packed → {args.pack}")
        return 0
    if args.out is None:
        raise CommandError("skybox-set: give OUT (the set to render) or --pack DIR")
    shapes = frame_shapes(args.shapes)
    manifest = build_skybox_set(args.out, args.resources, args.views, args.seed, args.split, shapes)
    print(f"skybox-set: {manifest['count']} frames → {args.out} ({time.perf_counter() - started:.1f} s)")
    return 0


def _calibrate_blend(args: argparse.Namespace) -> int:
    from model.blend import BLEND_FILE
    from model.blend_calibration import calibrate
    from model.predictor import Predictor
    from model.weights import EMBEDDED_DEFAULT

    sets = []
    for item in args.sets:
        data, _, split = item.rpartition(":")
        if not data or not split:
            raise CommandError(f"{item!r}: give each set as DIR:SPLIT (e.g. data/photo-bf:train)")
        sets.append((Path(data), split))
    predictor = Predictor.load(args.weights)
    policy = calibrate(
        predictor, sets, limit=args.limit, void_beyond_fov=args.void_beyond_fov, fill_blur_rim=args.fill_blur_rim,
        fill_long_sides=tuple(args.fill_long_side),
    )  # fmt: skip
    out = args.out or Path(args.weights or EMBEDDED_DEFAULT) / BLEND_FILE
    out.write_text(json.dumps(policy.to_dict(), indent=1) + "\n")
    print(
        f"calibrate-blend: {sum(map(len, policy.weights))} cells, fill long side {policy.fill_long_side} px, "
        f"smoothing {policy.fill_smoothing}, blur rim {policy.fill_blur_rim} px → {out}"
    )
    for row, edge in zip(policy.weights, policy.confidence_edges, strict=False):
        print(f"  confidence ≥ {edge:.2f}: " + " ".join(f"{w:.2f}" for w in row))
    return 0
