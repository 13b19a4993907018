"""The ``surveyor`` command line: one entry point, one sub-command module each.

Errors a person can fix (:class:`~surveyor.errors.UserInputError`, and argparse's own) print one
line on stderr and exit with code 2; no traceback, no usage block. The machine's problems
(:class:`~surveyor.errors.ResourceError`: disk full, permission, a lock) exit with code 1.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import NoReturn

from surveyor import __version__
from surveyor.errors import UserInputError
from surveyor.memory import keep_freed_memory

# Each module defines ``register(subparsers)`` adding its parser(s) with ``func=handler``; the
# modules import their heavy dependencies inside the handlers so ``surveyor --help`` stays fast.
COMMAND_MODULES = (
    "surveyor.commands.gui",
    "surveyor.commands.demo",
    "surveyor.commands.calibrate",
    "surveyor.commands.board",
    "surveyor.commands.transfer",
    "surveyor.commands.dbtools",
    "surveyor.commands.localize",
    "surveyor.commands.report",
    "surveyor.commands.devices",
)


class OneLineParser(argparse.ArgumentParser):
    """argparse, with a mistake reported as one line naming the command's ``--help``.

    Sub-parsers inherit the class (``add_subparsers`` uses the parent's type).
    """

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"surveyor: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="surveyor",
        description="Build and check visual indoor-positioning reference databases.",
    )
    parser.add_argument("--version", action="version", version=f"surveyor {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    keep_freed_memory()  # every command (and the GUI) runs image work: keep its buffers
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            args = parser.parse_args(["gui", *(argv or [])])
    except SystemExit as stop:  # argparse's one line (or --help) is printed: hand back its code
        return stop.code if isinstance(stop.code, int) else 2
    try:
        return int(args.func(args) or 0)
    except UserInputError as error:
        print(f"surveyor: error: {error}", file=sys.stderr)
        return error.exit_code
    except KeyboardInterrupt:
        print("surveyor: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (``surveyor … | head``): stop quietly, as Unix tools do.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
