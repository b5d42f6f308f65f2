"""The ``rvegen`` command: one subcommand per pipeline stage.

``main(argv)`` takes a list, so tests call it in-process. Exit status 0 on
success, 2 for a bad scene or input (the message names the entry and what was
expected), 1 for a failure in a stage. Heavy modules load inside the
subcommands, so ``--help`` and ``--version`` answer at once.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from rvegen._version import __version__
from rvegen.cli import check, mesh, pack, report, run, sweep

__all__ = ["main"]

_COMMANDS = {"run": run, "pack": pack, "mesh": mesh, "report": report, "check": check,
             "sweep": sweep}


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


def _on_sigterm(signum: int, frame: object) -> None:
    from rvegen.errors import Terminated

    raise Terminated("terminated (SIGTERM)")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status.

    Exit 0 on success, 2 for bad input, 1 for a failed stage or environment
    (a full or read-only disk, memory), 130 for Ctrl-C and 143 for SIGTERM,
    each with one line on stderr and no traceback.
    """
    import signal
    import threading

    parser = build_parser()
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.command is None:
        parser.print_help()
        return 2
    previous = None
    if args.command in ("run", "mesh"):  # before any thread exists and before the handler
        from rvegen.mesh.session import prime

        prime()
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        code = _execute(args)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    from rvegen.mesh.session import abandoned

    if abandoned() and argv is None:  # gmsh still runs in its thread: leave without finalising
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _execute(args: argparse.Namespace) -> int:
    from rvegen.errors import InputError, SceneError, StageError, Terminated

    name = f"rvegen {args.command}"
    try:
        return int(_COMMANDS[args.command].execute(args) or 0)
    except (SceneError, InputError) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    except StageError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 1
    except Terminated as exc:
        print(f"{name}: {exc if str(exc) != 'terminated (SIGTERM)' else 'terminated'} (SIGTERM); "
              "the output folder keeps the last complete stage", file=sys.stderr)
        return 143
    except KeyboardInterrupt as exc:
        print(f"{name}: interrupted{': ' + str(exc) if str(exc) else ''}; the output folder "
              "keeps the last complete stage", file=sys.stderr)
        return 130
    except MemoryError:
        print(f"{name}: out of memory; lower the scene's size or its [limits]", file=sys.stderr)
        return 1
    except OSError as exc:
        where = f" '{exc.filename}'" if getattr(exc, "filename", None) else ""
        print(f"{name}: cannot read or write{where}: {exc.strerror or exc}", file=sys.stderr)
        return 1
