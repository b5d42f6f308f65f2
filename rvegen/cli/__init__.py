"""The ``rvegen`` command: one subcommand per pipeline stage.

``main(argv)`` takes a list, so tests call it in-process. Exit status 0 on
success, 2 for a bad scene or input (the message names the entry and what was
expected), 1 for a failure in a stage. Heavy modules load inside the
subcommands, so ``--help`` and ``--version`` answer at once.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rvegen._version import __version__
from rvegen.cli import check, mesh, pack, report, run

__all__ = ["main"]

_COMMANDS = {"run": run, "pack": pack, "mesh": mesh, "report": report, "check": check}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="rvegen",
        description="Representative volume elements of particle packings.",
        epilog="Each subcommand has its own --help. Exit status: 0 success, "
               "2 bad scene or input, 1 a stage failed.")
    parser.add_argument("--version", action="version", version=f"rvegen {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in _COMMANDS.values():
        module.add_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    from rvegen.errors import InputError, SceneError, StageError

    parser = build_parser()
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(_COMMANDS[args.command].execute(args) or 0)
    except (SceneError, InputError) as exc:
        print(f"rvegen {args.command}: {exc}", file=sys.stderr)
        return 2
    except StageError as exc:
        print(f"rvegen {args.command}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"rvegen {args.command}: interrupted", file=sys.stderr)
        return 130
