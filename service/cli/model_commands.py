"""Model commands: ``info``, ``import-official``, ``export-onnx``, ``init-weights``, ``variants``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("info", help="print a weights directory's variant, size, parameters and provenance")
    p.add_argument("weights", nargs="?", default=None, help="weights directory (default: the embedded weights)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(handler=cmd_info)

    p = subparsers.add_parser("import-official", help="convert the authors' Lightning checkpoint (fishdreamer-s)")
    p.add_argument("checkpoint", type=Path, help="the released *.ckpt file")
    p.add_argument("out_dir", type=Path, help="output weights directory")
    p.add_argument(
        "--ppm-seed",
        type=int,
        default=0,
        help="seed for the PPM weights the release lacks, when the checkpoint carries none (default 0)",
    )
    p.set_defaults(handler=cmd_import_official)

    p = subparsers.add_parser("export-onnx", help="export weights to ONNX with a dynamic batch axis")
    p.add_argument("weights", nargs="?", default=None, help="weights directory (default: the embedded weights)")
    p.add_argument("--out", type=Path, default=None, help="output .onnx (default: WEIGHTS/model.onnx)")
    p.add_argument("--opset", type=int, default=17)
    p.set_defaults(handler=cmd_export_onnx)

    p = subparsers.add_parser("init-weights", help="write seeded, untrained weights of a variant (tests, benchmarks)")
    p.add_argument("variant", help="variant name, see `fishdreamer variants`")
    p.add_argument("out_dir", type=Path)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--img-size", type=int, default=None, help="native input size (multiple of 32)")
    p.set_defaults(handler=cmd_init_weights)

    p = subparsers.add_parser("variants", help="list the registered model variants")
    p.set_defaults(handler=cmd_variants)


def cmd_info(args: argparse.Namespace) -> int:
    from model.weights import EMBEDDED_DEFAULT, read_weights_info

    info = read_weights_info(args.weights or EMBEDDED_DEFAULT, verify_hash=True)
    summary = {
        "path": str(info.path),
        "variant": info.variant,
        "parameters": info.parameters,
        "tensors": info.tensors,
        "input_size": info.input_size,
        "num_classes": info.config.num_classes,
        "sha256": info.sha256,
        "provenance": info.provenance,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"summary     {one_line_summary(info)}")  # the answer first; the full provenance follows
    print(f"weights     {summary['path']}")
    print(f"variant     {info.variant}  ({info.config.description})")
    print(f"parameters  {info.parameters:,} in {info.tensors} tensors")
    print(f"input size  {info.input_size}x{info.input_size}, {info.config.num_classes} classes")
    print(f"sha256      {info.sha256}")
    print("provenance  " + json.dumps(info.provenance, indent=2).replace("\n", "\n            "))
    return 0


def one_line_summary(info: Any) -> str:
    """Variant, size, input and, when the provenance has them, training and validation in one line."""
    provenance = info.provenance if isinstance(info.provenance, dict) else {}
    parts = [info.variant, f"{info.parameters / 1e6:.1f} M parameters", f"{info.input_size} px input"]
    steps, data = provenance.get("steps"), provenance.get("data")
    if steps:
        samples = data.get("train_samples") if isinstance(data, dict) else None
        parts.append(f"trained {steps} steps" + (f" on {samples} frames" if samples else ""))
    elif provenance.get("source"):
        parts.append(f"from {provenance['source']}")
    validation = provenance.get("validation")
    if isinstance(validation, dict) and "miou" in validation:
        scores = f"validation mIoU {validation['miou']:.1f} %"
        if "psnr" in validation:
            scores += f", PSNR {validation['psnr']:.2f} dB"
        parts.append(scores + (f" ({validation['count']:.0f} frames)" if "count" in validation else ""))
    return "; ".join(parts)


def cmd_import_official(args: argparse.Namespace) -> int:
    from model.official import import_official

    result = import_official(args.checkpoint, args.out_dir, ppm_seed=args.ppm_seed)
    print(result.ppm_note)
    print(f"wrote {result.out_dir} (fishdreamer-s, 472 release tensors + PPM)")
    return 0


def cmd_export_onnx(args: argparse.Namespace) -> int:
    from model.export import export_onnx, external_data_path
    from model.predictor import onnx_stamp
    from model.weights import load_weights

    model, info = load_weights(args.weights)
    out = args.out or info.path / "model.onnx"
    export_onnx(model, info.input_size, out, opset=args.opset)
    out.with_suffix(".sha256").write_text(onnx_stamp(info) + "\n")  # lets the onnxruntime runtime reuse this export
    data = external_data_path(out)
    beside = f", weights in {data.name} beside it" if data.exists() else ""
    print(f"wrote {out} ({info.variant}, input [batch, 3, {info.input_size}, {info.input_size}]{beside})")
    return 0


def cmd_init_weights(args: argparse.Namespace) -> int:
    import torch

    from model.registry import create_model, get_config
    from model.weights import save_weights

    overrides = {"img_size": args.img_size} if args.img_size else {}
    config = get_config(args.variant, **overrides)
    torch.manual_seed(args.seed)
    model = create_model(config)
    provenance = {"source": "init-weights (untrained)", "seed": args.seed}
    print(f"wrote {save_weights(model, config, args.out_dir, provenance)} (untrained {config.name})")
    return 0


def cmd_variants(args: argparse.Namespace) -> int:
    from model.registry import get_config, list_variants

    for name in list_variants():
        print(f"{name:32s} {get_config(name).description}")
    return 0
