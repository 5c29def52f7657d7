"""The packages' layering, read from their sources (every import, function-local ones too). No ROS."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"
PROJECT = (
    "loco_core",
    "loco_bag",
    "loco_trdp",
    "loco_pcc",
    "loco_ros",
    "loco_sim",
    "loco_estimator",
    "loco_slip_control",
    "loco_offline",
    "loco_pcc_bridge",
    "loco_analysis",
    "loco_launch",
    "loco_sweep",
    "loco_bench",
    "loco_cli",
)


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
    stdlib = set(sys.stdlib_module_names) | {"__future__", "_typeshed"}  # _typeshed: type checking only
    out = {}
    for path, roots in imported_roots(package).items():
        bad = roots - stdlib - allowed - {package}
        if bad:
            out[path] = bad
    return out


def test_the_scan_sees_function_local_imports():
    source = (SRC / "loco_launch/loco_launch/graph.py").read_text()
    assert "\n    from loco_trdp.udp import" in source and "\nfrom loco_trdp" not in source
    assert "loco_trdp" in imported_roots("loco_launch")["loco_launch/loco_launch/graph.py"]


def test_loco_core_depends_on_no_other_project_package():
    assert offending("loco_core", {"numpy", "scipy", "yaml", "numba"}) == {}


def test_loco_bag_is_ros_free_and_needs_only_loco_core_and_rosbags():
    assert offending("loco_bag", {"numpy", "yaml", "rosbags", "loco_core"}) == {}


ROS_ROOTS = {
    "rclpy",
    "rcl_interfaces",
    "rosgraph_msgs",
    "builtin_interfaces",
    "std_msgs",
    "sensor_msgs",
    "geometry_msgs",
    "diagnostic_msgs",
    "loco_msgs",
    "loco_ros",
}


ROS_PACKAGES = ("loco_ros", "loco_launch", "loco_bench", "loco_cli")
"""ROS throughout: loco_ros, the graph's launcher and live readers, the benchmarks that drive the graph, the command."""


def test_ros_is_imported_only_by_loco_ros_the_nodes_the_launcher_the_benchmarks_and_the_command():
    """Everything else (cores, PCC sides' cores, bag and type I/O, the offline loop, the analysis, the sweeps)
    runs without the ROS runtime."""
    users = {
        path
        for package in PROJECT
        if package not in ROS_PACKAGES
        for path, roots in imported_roots(package).items()
        if roots & ROS_ROOTS
    }
    assert {path for path in users if not path.endswith("/node.py")} == set()


def test_loco_trdp_is_ros_free_and_needs_only_loco_core():
    assert offending("loco_trdp", {"numpy", "loco_core"}) == {}


def test_loco_pcc_is_ros_free_and_below_every_pcc_side():
    """The port and the loop know no side: the simulated PCC and the bridge both build on them."""
    assert offending("loco_pcc", set()) == {}
    for side in ("loco_sim", "loco_pcc_bridge"):
        assert any("loco_pcc" in roots for roots in imported_roots(side).values()), side


PCC_SIDES = (
    "loco_offline/loco_offline/closed_loop.py",
    "loco_sim/loco_sim/node.py",
    "loco_sim/loco_sim/pcc_emulator.py",
    "loco_pcc_bridge/loco_pcc_bridge/node.py",
)


@pytest.mark.parametrize("path", PCC_SIDES)
def test_every_pcc_side_runs_on_the_one_loop(path):
    """The offline loop, the sim node, the emulator and the bridge node drive a port with loco_pcc's PccLoop;
    the tick schedule and the link start are loco_pcc's alone (written once)."""
    tree = ast.parse((SRC / path).read_text())
    names = {
        alias.name
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("loco_pcc.")
        for alias in node.names
    }
    assert "PccLoop" in names and not names & {"TickSchedule", "LinkStart"}


def test_the_tick_schedule_and_link_start_are_written_once():
    defined = {
        path
        for package in PROJECT
        for path in imported_roots(package)
        if any(
            isinstance(node, ast.ClassDef) and node.name in ("TickSchedule", "LinkStart")
            for node in ast.walk(ast.parse((SRC / path).read_text()))
        )
    }
    assert defined == {"loco_pcc/loco_pcc/clock.py"}


@pytest.mark.parametrize("side, other", [("loco_sim", "loco_pcc_bridge"), ("loco_pcc_bridge", "loco_sim")])
def test_no_pcc_side_imports_the_other(side, other):
    """The simulated PCC (sim node, emulator) and the bridge to a real one share loco_trdp, never each other."""
    uses = {path for path, roots in imported_roots(side).items() if other in roots}
    assert uses == set()


@pytest.mark.parametrize("package", [p for p in PROJECT if p != "loco_cli"])
def test_nothing_imports_the_command_package(package):
    uses = {path for path, roots in imported_roots(package).items() if "loco_cli" in roots}
    assert uses == set()


def module_graph() -> dict[str, set[str]]:
    """Project module -> the project modules it imports (absolute and relative, function-local too)."""
    modules = {}
    for path in SRC.glob("*/*/**/*.py"):
        parts = list(path.relative_to(SRC).parts[1:])
        parts[-1] = parts[-1][:-3]
        if parts[-1] == "__init__":
            parts.pop()
        modules[".".join(parts)] = path
    graph = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                deps.update(alias.name for alias in node.names if alias.name in modules)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                deps.update(m for m in [base] + [f"{base}.{a.name}" for a in node.names] if m in modules)
        graph[name] = deps - {name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The graph's strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycle_between_project_modules():
    graph = module_graph()
    assert "loco_estimator.pitch" in graph["loco_estimator.simplified"]  # the scan resolves imports
    assert cycles(graph) == []


def package_graph() -> dict[str, set[str]]:
    """Project package -> the other project packages its modules import (function-local imports too)."""
    return {
        package: {
            root for roots in imported_roots(package).values() for root in roots if root in PROJECT and root != package
        }
        for package in PROJECT
    }


def test_no_import_cycle_between_project_packages():
    assert cycles(package_graph()) == []


LAYERS = (("loco_cli",), ("loco_bench",), ("loco_sweep", "loco_launch"), ("loco_analysis",), ("loco_offline",))
"""The upper layers, top down: a package imports only packages of the layers below its own (the cores below all)."""


@pytest.mark.parametrize("layer", range(len(LAYERS)))
def test_the_upper_packages_import_only_downwards(layer):
    above = {package for upper in LAYERS[: layer + 1] for package in upper}
    uses = {package: package_graph()[package] & above for package in LAYERS[layer]}
    assert uses == {package: set() for package in LAYERS[layer]}


def test_every_node_is_at_most_200_lines():
    """A node only converts messages, parameters and timers to calls of its core."""
    lengths = {str(path.relative_to(SRC)): len(path.read_text().splitlines()) for path in SRC.glob("*/*/node.py")}
    assert len(lengths) == 4 and max(lengths.values()) <= 200, lengths


def test_the_command_package_is_only_the_command():
    """loco_cli is the `loco` command; analysis, sweeps, benchmarks and the launcher are packages of their own."""
    lines = sum(len(path.read_text().splitlines()) for path in (SRC / "loco_cli" / "loco_cli").rglob("*.py"))
    assert lines <= 2500, lines
