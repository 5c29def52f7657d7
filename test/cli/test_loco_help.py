"""The `loco` entry point: help lists the registered subcommands, user errors are one line."""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
import types
from pathlib import Path

import pytest

from loco_cli import main as loco_main
from loco_cli.commands import COMMAND_MODULES

LOCO = Path(sys.executable).with_name("loco")


def _run_loco(*args: str) -> subprocess.CompletedProcess[str]:
    assert LOCO.exists(), f"console script not installed at {LOCO}"
    return subprocess.run([str(LOCO), *args], capture_output=True, text=True, timeout=60, check=False)


def _fake_command(name: str, error: BaseException) -> types.ModuleType:
    module = types.ModuleType(f"fake_{name}")
    module.NAME = name
    module.HELP = f"fake {name}"
    module.add_arguments = lambda parser: parser.add_argument("--value", default="x")

    def run(args: argparse.Namespace) -> int:
        raise error

    module.run = run
    return module


def test_help_lists_every_registered_subcommand() -> None:
    result = _run_loco("--help")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage: loco")
    names = [importlib.import_module(m).NAME for m in COMMAND_MODULES]
    assert "env" in names
    for name in names:
        assert f"    {name} " in result.stdout, f"{name} missing from loco --help"


def test_every_command_module_has_the_registry_interface() -> None:
    for module in loco_main.load_commands():
        assert isinstance(module.NAME, str) and module.NAME
        assert isinstance(module.HELP, str) and module.HELP
        assert callable(module.add_arguments) and callable(module.run)


@pytest.mark.ros  # imports rclpy and the built loco_msgs rclpy classes
def test_env_reports_versions_and_loco_msgs() -> None:
    result = _run_loco("env")
    assert result.returncode == 0, result.stderr
    for label in ("rclpy", "numpy", "scipy", "control", "rosbags"):
        assert any(line.startswith(label + " ") for line in result.stdout.splitlines()), label
    assert "not installed" not in result.stdout
    loco_msgs_line = next(line for line in result.stdout.splitlines() if line.startswith("loco_msgs"))
    assert " ok " in loco_msgs_line + " ", loco_msgs_line


def test_unknown_subcommand_is_a_usage_error() -> None:
    result = _run_loco("no-such-command")
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert result.stderr.splitlines()[-1].startswith("loco: error: ")


@pytest.mark.parametrize("error_type", loco_main.USER_ERRORS)
def test_user_error_prints_one_line_without_traceback(capsys, error_type) -> None:
    command = _fake_command("fail", error_type("bad value in\nfile.yaml: key 'mass'"))
    code = loco_main.main(["fail"], commands=[command])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.out == ""
    assert captured.err == "loco: error: bad value in file.yaml: key 'mass'\n"


def test_user_error_in_a_process_has_no_traceback() -> None:
    script = (
        "import sys, types\n"
        "from loco_cli import main as m\n"
        "c = types.ModuleType('c'); c.NAME = 'fail'; c.HELP = 'fail'\n"
        "c.add_arguments = lambda p: None\n"
        "def run(args): raise m.USER_ERRORS[0]('scenario file missing: x.yaml')\n"
        "c.run = run\n"
        "sys.exit(m.main(['fail'], commands=[c]))\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 2
    assert result.stderr == "loco: error: scenario file missing: x.yaml\n"


def test_a_bug_keeps_its_traceback() -> None:
    command = _fake_command("crash", ZeroDivisionError("division by zero"))
    with pytest.raises(ZeroDivisionError):
        loco_main.main(["crash"], commands=[command])


HEAVY = ("rclpy", "matplotlib", "numba", "loco_launch", "loco_sweep", "dask")
"""Not imported by `loco`'s argparse set-up; nor any benchmark (loco_bench itself is only the targets' names)."""


def test_loading_the_commands_imports_nothing_heavy() -> None:
    """The commands' argparse set-up stays cheap: each imports its heavy modules inside run()."""
    script = (
        "import json, sys\n"
        "import loco_cli.main\n"
        "loco_cli.main.build_parser(loco_cli.main.load_commands())\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r}\n"
        "                        or m.startswith('loco_bench.'))))\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=True)
    assert result.stdout.strip() == "[]"


def test_the_run_commands_compositions_are_the_launchers() -> None:
    from loco_cli.commands.run import COMPOSE_CHOICES
    from loco_launch.graph import COMPOSITIONS

    assert COMPOSE_CHOICES == tuple(COMPOSITIONS)
