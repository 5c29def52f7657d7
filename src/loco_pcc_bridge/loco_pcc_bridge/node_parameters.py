"""The bridge node's ROS parameters (loco_pcc_bridge.node declares them), ROS-free: name -> (default, description
with units, range or choices). config/loco_pcc_bridge.yaml sets them; docs/pcc-link.md explains the link's."""

from __future__ import annotations

from typing import Any

from loco_pcc_bridge.link import LINK_PARAMETERS

RECEIVE_MODES = ("spin", "thread")  # spin: the lowest latency (docs/benchmarks.md); thread: any executor

BRIDGE_PARAMETERS: dict[str, tuple[Any, str, dict[str, Any]]] = {  # name: default, description, range or choices
    "scenario_file": (
        "",
        "train/run configuration (a scenario file): published latched on `scenario`; its noise "
        "gives the covariances, its PCC rate the period",
        {},
    ),
    **LINK_PARAMETERS,
    "receive_mode": (
        "spin",
        "spin: the executor's thread polls the socket between its other work, spin-waiting "
        "(no wake-up; costs a core; lowest latency, docs/benchmarks.md; needs loco_ros.process's "
        "loop); thread: a thread blocks on the socket and publishes (any executor)",
        {"choices": RECEIVE_MODES},
    ),
    "diagnostics_period_s": (1.0, "/diagnostics period, s", {"minimum": 0.01, "maximum": 60.0}),
    "autostart": (False, "configure and activate at start-up (no lifecycle manager)", {}),
    "wait_for_subscribers": (
        0,
        "matched motor_feedback subscribers (and >= 1 torque_command publisher) before "
        "the bridge reports the graph connected, count",
        {"minimum": 0, "maximum": 100},
    ),
    "start_timeout_s": (
        60.0,
        "give up when the graph is not connected after this long, s",
        {"minimum": 0.1, "maximum": 3600.0},
    ),
}
