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
# groups that may lack their third-party stack (a GPU image with torch alone has no uvicorn or pydantic): their
# commands, which then say what to install; any other group's missing package is an error, as ever
OPTIONAL_GROUPS = {"service.cli.serve_commands": ("serve",)}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fishdreamer", description="Fisheye semantic completion: model, data, training and serving."
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            if name not in OPTIONAL_GROUPS or exc.name is None or exc.name.split(".")[0] in ("model", "service"):
                raise  # a required group's package, or our own code, is missing: never hide that
            _register_missing(subparsers, OPTIONAL_GROUPS[name], exc.name)
            continue
        module.register(subparsers)
    return parser


def _register_missing(subparsers: argparse._SubParsersAction, commands: tuple[str, ...], package: str) -> None:
    for command in commands:
        # no option prefix: whatever the user typed after the command lands in ``rest``, and the handler explains
        stub = subparsers.add_parser(
            command, help=f"(unavailable: needs the {package} package)", add_help=False, prefix_chars="\x01"
        )
        stub.add_argument("rest", nargs="*")
        stub.set_defaults(handler=_missing_handler(command, package))


def _missing_handler(command: str, package: str):
    def handler(_args: argparse.Namespace) -> int:
        raise CommandError(f"`{command}` needs the {package} package: install the project (make venv)")

    return handler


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
