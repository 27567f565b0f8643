"""The `dynaguide` command: thin — each layer registers its own sub-commands (``add_commands``)."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# modules that own commands, in the order `dynaguide --help` lists them
COMMAND_MODULES = (
    "dynaguide.experiments.demo",
    "dynaguide.experiments.touchcubes",
    "dynaguide.envs.touchcubes_commands",
    "dynaguide.envs.playtable.commands",
    "dynaguide.encoders.commands",
    "dynaguide.eval",
    "dynaguide.bench",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dynaguide", description=__import__("dynaguide").__doc__)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except (FileNotFoundError, FileExistsError, ValueError, KeyError, TypeError) as error:
        # bad input (missing artifact, wrong shape, mismatched dataset): the message names the fix
        if os.environ.get("DYNAGUIDE_TRACEBACK"):
            raise
        print(f"dynaguide {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
