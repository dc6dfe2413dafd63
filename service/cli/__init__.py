"""The ``fishdreamer`` command. Each command group lives in its own module with a ``register``."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from model.errors import FishDreamerError

# Modules that add subcommands; each exposes ``register(subparsers)``. Imported lazily so a
# missing optional group never breaks the others.
COMMAND_MODULES = (
    "service.cli.model_commands",
    "service.cli.data_commands",
    "service.cli.real_data_commands",
    "service.cli.train_commands",
    "service.cli.serve_commands",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fishdreamer", description="Fisheye semantic completion: model, data, training and serving."
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (CommandError, FishDreamerError) as exc:
        print(f"fishdreamer {args.command}: error: {exc}", file=sys.stderr)
        return 2


class CommandError(Exception):
    """A user-facing failure: printed as one line, exit code 2, no traceback."""


if __name__ == "__main__":
    sys.exit(main())
