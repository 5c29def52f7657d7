"""A component container: several of the graph's nodes in one process, one executor.

    python -m loco_ros.container \\
        loco_slip_control.node:ControllerNode --ros-args --params-file config/loco_slip_control.yaml -- \\
        loco_estimator.node:EstimatorNode --ros-args --params-file config/loco_estimator.yaml -- \\
        loco_sim.node:SimNode --ros-args --params-file config/loco_sim.yaml -p scenario:=... --

ROS 2's answer to per-message cost is composition (rclcpp's component_container): the
nodes stay separate nodes on the same topics, QoS and parameters, but share a process,
so a sample crosses from one to the next by Fast DDS's intra-process delivery instead of
a shared-memory hand-over that must wake another process (what that costs:
docs/benchmarks.md). Each component is `module:Class` followed by its own `--ros-args ... --`, parsed
for that node alone (parameters files, -p, -r), exactly as if it ran on its own with
`python -m module`. The nodes are unchanged; only the process boundary moves.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any, Callable, Sequence

from loco_ros.node_helpers import EXIT_FATAL, NodeError, fatal
from loco_ros.process import run_nodes

NODE_NAME = "loco_container"


def parse_components(argv: Sequence[str]) -> list[tuple[str, Callable[..., Any], list[str]]]:
    """[(node name, node class, its --ros-args)] from `module:Class [--ros-args ... --]`..."""
    components = []
    i = 0
    while i < len(argv):
        spec = argv[i]
        if spec.startswith("-") or ":" not in spec:
            raise NodeError(f"expected a component `module:Class`, got {spec!r}")
        module_name, class_name = spec.split(":", 1)
        try:
            module = importlib.import_module(module_name)
            factory = getattr(module, class_name)
        except (ImportError, AttributeError):
            raise NodeError(f"component {spec}: no such module or class") from None
        i += 1
        ros_args: list[str] = []
        if i < len(argv) and argv[i] == "--ros-args":
            end = argv.index("--", i) if "--" in argv[i:] else len(argv)
            ros_args = list(argv[i:end])
            i = end + 1
        components.append((getattr(module, "NODE_NAME", class_name), factory, ros_args))
    if not components:
        raise NodeError("no components given (module:Class [--ros-args ... --] ...)")
    return components


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    try:
        components = parse_components(argv[1:])
    except NodeError as error:
        fatal(NODE_NAME, str(error))
        return EXIT_FATAL
    return run_nodes(components, argv)


if __name__ == "__main__":
    sys.exit(main())
