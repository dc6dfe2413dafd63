"""``fishdreamer train CONFIG``: train a FishDreamer variant on a derived set (model.train)."""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

from service.cli import CommandError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train FishDreamer on a set written by `fishdreamer derive`",
        description="Train with the paper's losses from one TOML config (see configs/train_*.toml). "
        "Writes OUT/metrics.jsonl, OUT/checkpoints/{step_N,last}.pt and, when run.steps is reached, "
        "the generator in the project's weights format under OUT/weights.",
    )
    parser.add_argument("config", type=Path, help="training config (TOML)")
    parser.add_argument("--resume", type=Path, metavar="CKPT", help="continue exactly from this checkpoint")
    parser.add_argument(
        "--max-steps", type=int, metavar="N",
        help="stop at global step N (the learning-rate schedule still spans run.steps)",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, metavar="DIR", help="output directory (overrides run.out_dir)")
    parser.add_argument("--data", type=Path, metavar="DIR", help="derived set to train on (overrides data.root)")
    parser.add_argument("--device", help="cpu, cuda, cuda:N or auto (overrides run.device)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (logs still go to JSONL)")
    parser.add_argument(
        "--set", nargs="*", default=[], metavar="SECTION.KEY=VALUE",
        help="override config entries (TOML literals), e.g. run.steps=6000 data.num_workers=12",
    )  # fmt: skip
    parser.add_argument(
        "--time-limit", type=float, metavar="SECONDS",
        help="stop (with a checkpoint, resumable) after the first step that ends this long after training began",
    )  # fmt: skip
    parser.add_argument(
        "--export-from", type=Path, metavar="CKPT",
        help="do not train: write CKPT's generator as weights into --out (e.g. the checkpoint with the best val)",
    )  # fmt: skip
    parser.set_defaults(handler=run_train)


def run_train(args: argparse.Namespace) -> int:
    from model.train.config import apply_overrides, load_config, validate
    from model.train.trainer import train

    config = apply_overrides(load_config(args.config), args.set)
    if args.export_from is not None:
        from model.train.trainer import export_checkpoint

        if args.out is None or not args.export_from.is_file():
            raise CommandError("--export-from CKPT needs an existing checkpoint file and --out DIR")
        print(export_checkpoint(args.export_from, args.out))
        return 0
    if args.out is not None:
        config.run.out_dir = str(args.out)
    if args.data is not None:
        config.data.root = str(args.data)
    if args.device is not None:
        config.run.device = args.device
    if args.no_progress:
        config.run.progress = False
    if args.max_steps is not None and args.max_steps < 0:
        raise CommandError("--max-steps must be >= 0")
    if args.time_limit is not None and args.time_limit <= 0:
        raise CommandError("--time-limit must be > 0 seconds")
    if args.resume is not None and not args.resume.is_file():
        raise CommandError(f"--resume {args.resume}: no such checkpoint file")
    validate(config)
    command = ["fishdreamer", "train", str(args.config)]
    for flag in ("resume", "max_steps", "out", "data", "device", "time_limit"):
        if getattr(args, flag) is not None:
            command += [f"--{flag.replace('_', '-')}", str(getattr(args, flag))]
    if args.set:
        command += ["--set", *args.set]
    provenance = {"command": shlex.join(command), "resumed_from": str(args.resume) if args.resume else None}
    result = train(config, resume=args.resume, max_steps=args.max_steps, provenance=provenance,
                   time_limit_s=args.time_limit)  # fmt: skip
    summary = {
        "step": result.step,
        "wall_time_s": round(result.wall_time_s, 1),
        "checkpoint": str(result.last_checkpoint) if result.last_checkpoint else None,
        "weights": str(result.weights_dir) if result.weights_dir else None,
        "validation": result.validation,
        "metrics_log": str(Path(config.run.out_dir) / "metrics.jsonl"),
    }
    print(json.dumps(summary, indent=2))
    return 0
