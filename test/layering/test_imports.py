"""The packages' layering, read from their sources (every import, function-local ones too). No ROS."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"
PROJECT = ("loco_core", "loco_trdp", "loco_ros", "loco_sim", "loco_estimator", "loco_slip_control",
           "loco_pcc_bridge", "loco_cli")


def imported_roots(package: str) -> dict[str, set[str]]:
    """Top-level module names each source file of `package` imports, by file."""
    found = {}
    for path in sorted((SRC / package / package).rglob("*.py")):
        roots = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                roots.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                roots.add(node.module.split(".")[0])
        found[str(path.relative_to(SRC))] = roots
    return found


def offending(package: str, allowed: set[str]) -> dict[str, set[str]]:
    """Imports outside the standard library and `allowed`, by file."""
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    out = {}
    for path, roots in imported_roots(package).items():
        bad = roots - stdlib - allowed - {package}
        if bad:
            out[path] = bad
    return out


def test_the_scan_sees_function_local_imports():
    source = (SRC / "loco_cli/loco_cli/graph.py").read_text()
    assert "\n    from loco_trdp.udp import" in source and "\nfrom loco_trdp" not in source
    assert "loco_trdp" in imported_roots("loco_cli")["loco_cli/loco_cli/graph.py"]


def test_loco_core_depends_on_no_other_project_package():
    assert offending("loco_core", {"numpy", "scipy", "yaml", "numba"}) == {}


def test_loco_trdp_is_ros_free_and_needs_only_loco_core():
    assert offending("loco_trdp", {"numpy", "loco_core"}) == {}


@pytest.mark.parametrize("side, other", [("loco_sim", "loco_pcc_bridge"), ("loco_pcc_bridge", "loco_sim")])
def test_no_pcc_side_imports_the_other(side, other):
    """The simulated PCC (sim node, emulator) and the bridge to a real one share loco_trdp, never each other."""
    uses = {path for path, roots in imported_roots(side).items() if other in roots}
    assert uses == set()


@pytest.mark.parametrize("package", [p for p in PROJECT if p != "loco_cli"])
def test_nothing_imports_the_command_package(package):
    uses = {path for path, roots in imported_roots(package).items() if "loco_cli" in roots}
    assert uses == set()
