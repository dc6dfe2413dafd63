"""Seconds per training step for a config, on its own data: ``python -m model.train.benchmark CONFIG``.

``--set section.key=value`` overrides config entries (TOML literals), e.g. turning the expensive
losses off: ``--set loss.lambda_adv=0 loss.lambda_fm=0 loss.lambda_hp=0 loss.lambda_lovasz=0``.
The first step (allocator and kernel warm-up) is reported separately; nothing is written to disk.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from model.train.config import TrainConfig, TrainConfigError, load_config, tomllib, validate


def apply_overrides(config: TrainConfig, assignments: list[str]) -> TrainConfig:
    table = config.to_dict()
    for assignment in assignments:
        key, sep, literal = assignment.partition("=")
        section, _, name = key.partition(".")
        if not sep or section not in table or not name:
            raise TrainConfigError(f"--set {assignment!r}: expected section.key=value, e.g. loss.lambda_adv=0")
        table[section][name] = tomllib.loads(f"v = {literal}")["v"]
    config = TrainConfig.from_dict(table, where="--set")
    validate(config)
    return config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m model.train.benchmark", description=__doc__)
    parser.add_argument("config", type=Path)
    parser.add_argument("--steps", type=int, default=6, help="timed steps after the warm-up step")
    parser.add_argument("--set", nargs="*", default=[], metavar="SECTION.KEY=VALUE")
    args = parser.parse_args(argv)

    import torch

    from model.train.trainer import Trainer

    config = apply_overrides(load_config(args.config), args.set)
    config.run.progress = False
    trainer = Trainer(config)
    batches = iter(trainer._loader())
    times = []
    for _ in range(args.steps + 1):
        batch = next(batches)  # data loading is excluded: the step is what the config changes
        started = time.perf_counter()
        trainer.train_step(batch)
        times.append(time.perf_counter() - started)
    report = {
        "config": str(args.config),
        "overrides": args.set,
        "image_size": config.data.image_size,
        "batch_size": config.optim.batch_size,
        "device": str(trainer.device),
        "amp": config.run.amp,
        "threads": torch.get_num_threads(),
        "warmup_step_s": round(times[0], 2),
        "median_step_s": round(statistics.median(times[1:]), 2),
        "mean_step_s": round(statistics.fmean(times[1:]), 2),
    }
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
