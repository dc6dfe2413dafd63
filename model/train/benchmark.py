"""Seconds per training step for a config, on its own data: ``python -m model.train.benchmark CONFIG``.

``--set section.key=value`` overrides config entries (TOML literals), e.g. turning the expensive
losses off: ``--set loss.lambda_adv=0 loss.lambda_fm=0 loss.lambda_hp=0 loss.lambda_lovasz=0``.
The first step (allocator and kernel warm-up) is reported separately; nothing is written to disk.
``median_step_s`` is the step alone (labelled and label-free batches); ``median_wall_step_s`` adds the wait
for the loaders, and ``steady_wall_step_s`` is its mean over the later half of the steps, once the loaders'
prefetch is used up: what a long run's wall time sees (``scripts/gpu_session`` sizes its run by it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from model.train.config import apply_overrides, load_config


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
    extras = None  # the label-free stream trains in every step too: its batch is part of the step
    if trainer.unlabelled_set is not None:
        extras = iter(trainer._loader(trainer.unlabelled_set, trainer.unlabelled_sampler))
    times, walls = [], []
    for _ in range(args.steps + 1):
        began = time.perf_counter()
        batch, extra = next(batches), next(extras) if extras is not None else None
        started = time.perf_counter()  # the step alone: what the config's model and losses cost
        trainer.train_step(batch, extra)
        if trainer.device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - started)
        walls.append(time.perf_counter() - began)  # with the wait for data: what a run's wall time sees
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
        "median_wall_step_s": round(statistics.median(walls[1:]), 4),
        # the later half only: the loaders prefetch num_workers × 2 batches during the warm-up step, so
        # early steps find their data ready and hide a run that the loaders hold back
        "steady_wall_step_s": round(statistics.fmean(walls[1:][len(walls[1:]) // 2 :]), 4),
    }
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
