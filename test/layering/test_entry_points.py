"""Every node (and the recorder, the container, the PCC emulator) has a console script: ros2 run's contract."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"
EXECUTABLES = {
    "loco_sim_node": "loco_sim.node",
    "loco_pcc_emulator": "loco_sim.pcc_emulator",
    "loco_estimator_node": "loco_estimator.node",
    "loco_slip_control_node": "loco_slip_control.node",
    "loco_pcc_bridge_node": "loco_pcc_bridge.node",
    "loco_recorder": "loco_ros.recorder",
    "loco_container": "loco_ros.container",
}


def console_scripts() -> dict[str, str]:
    return {
        ep.name: ep.value for ep in importlib.metadata.entry_points(group="console_scripts") if ep.name in EXECUTABLES
    }


def test_every_node_module_is_listed():
    nodes = {f"{p.parent.name}.node" for p in SRC.glob("*/*/node.py")}
    assert nodes <= set(EXECUTABLES.values())


@pytest.mark.parametrize("name", sorted(EXECUTABLES))
def test_console_script_points_at_the_modules_main(name):
    assert console_scripts().get(name) == f"{EXECUTABLES[name]}:main"
