"""``loco``: argparse front end that dispatches to the modules in :mod:`loco_cli.commands`."""

from __future__ import annotations

import argparse
import gc
import importlib
import sys
from collections.abc import Sequence
from types import ModuleType

from loco_cli.commands import COMMAND_MODULES
from loco_core.errors import LocoError

PROG = "loco"
#: Exit code for a user error (bad file, bad value), as argparse uses for bad arguments.
EXIT_USER_ERROR = 2
#: Exit code after Ctrl-C, as a shell reports SIGINT.
EXIT_INTERRUPTED = 130


class CliError(Exception):
    """A user mistake detected by the command line itself (not by the library)."""


#: Exceptions that report a user mistake: printed as one line ``loco: error: <message>``,
#: exit code 2, no traceback. Anything else is a bug and keeps its traceback.
USER_ERRORS: tuple[type[BaseException], ...] = (CliError, LocoError)

_REQUIRED_ATTRS = ("NAME", "HELP", "add_arguments", "run")


def load_commands(module_names: Sequence[str] = COMMAND_MODULES) -> list[ModuleType]:
    """Import the subcommand modules and check that each has the registry interface."""
    modules = []
    for module_name in module_names:
        module = importlib.import_module(module_name)
        missing = [attr for attr in _REQUIRED_ATTRS if not hasattr(module, attr)]
        if missing:
            raise TypeError(f"subcommand module {module_name} lacks {', '.join(missing)}")
        modules.append(module)
    return modules


def build_parser(commands: Sequence[ModuleType]) -> argparse.ArgumentParser:
    """The top-level parser with one subparser per command module."""
    parser = argparse.ArgumentParser(
        prog=PROG, description="Locomotive wheel-slip estimation and control: simulate, estimate, control, report."
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in commands:
        sub = subparsers.add_parser(command.NAME, help=command.HELP, description=command.HELP)
        command.add_arguments(sub)
        sub.set_defaults(_run=command.run)
    return parser


RUNTIME_GUARD = "LOCO_RUNTIME_ENV"
"""Set in a re-executed `loco`, so that a broken environment cannot make it re-execute forever."""


def _ensure_runtime() -> None:
    """Re-execute this `loco` with the run-time environment (loco_launch.runtime) when the caller's shell lacks it."""
    import os

    from loco_launch.runtime import INSTALL, runtime_environment

    env = runtime_environment(os.environ)
    if env == dict(os.environ) or os.environ.get(RUNTIME_GUARD):
        return
    if not (INSTALL / "lib").is_dir():
        return  # loco_msgs not built: the commands that need it say so themselves
    env[RUNTIME_GUARD] = "1"
    os.execve(sys.executable, [sys.executable, "-m", "loco_cli.main", *sys.argv[1:]], env)


def main(argv: Sequence[str] | None = None, *, commands: Sequence[ModuleType] | None = None) -> int:
    """Parse ``argv`` (default: ``sys.argv[1:]``), run the subcommand, return its exit code."""
    if argv is None:
        _ensure_runtime()  # the ROS run-time environment, however `loco` was started
    if commands is None:
        commands = load_commands()
    parser = build_parser(commands)
    args = parser.parse_args(argv)
    try:
        return int(args._run(args))
    except USER_ERRORS as exc:
        message = " ".join(str(exc).split()) or type(exc).__name__
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if argv is None:  # the process ends with the command: spare its exit a cyclic collection of the whole
            gc.freeze()  # heap (numba's and matplotlib's objects: about 0.5 s; docs/benchmarks.md)


if __name__ == "__main__":
    # `python -m loco_cli.main`: run the imported module's main(), not this __main__ copy, so that
    # the commands' `from loco_cli.main import CliError` is the class USER_ERRORS catches.
    from loco_cli.main import main as _main

    sys.exit(_main())
