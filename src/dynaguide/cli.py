"""The `dynaguide` command: thin — each layer registers its own sub-commands (``add_commands``)."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# modules that own commands, in the order `dynaguide --help` lists them
COMMAND_MODULES = (
    "dynaguide.experiments.demo",
    "dynaguide.experiments.touchcubes.commands",
    "dynaguide.envs.touchcubes.commands",
    "dynaguide.envs.playtable.commands",
    "dynaguide.experiments.playtable.commands",
    "dynaguide.experiments.playtable.paper",
    "dynaguide.encoders.commands",
    "dynaguide.eval",
    "dynaguide.bench",
    "dynaguide.datasets.commands",
)


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad option ends in one line naming it (sub-parsers inherit the class)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


# user errors: a missing or damaged file, a bad value, a mismatched dataset; their messages name the fix
USER_ERRORS = (OSError, ValueError, KeyError, TypeError, FloatingPointError)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="dynaguide", description=__import__("dynaguide").__doc__)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run a command; returns its exit status (2 for a user error, printed as one line on stderr)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # --help, or a bad option (already printed)
        return stop.code if isinstance(stop.code, int) else 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except USER_ERRORS as error:
        if os.environ.get("DYNAGUIDE_TRACEBACK"):
            raise
        message = error.args[0] if isinstance(error, KeyError) and error.args else error
        print(f"dynaguide {args.command}: error: {' '.join(str(message).split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
