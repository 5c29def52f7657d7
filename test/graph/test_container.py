"""loco_ros.container: components and their own --ros-args; a composed real-time run."""

from __future__ import annotations

import numpy as np
import pytest

from graph_helpers import short_scenario
from loco_core.signals import TIMING_CODES
from loco_bag.bag import read_bag
from loco_ros.container import parse_components
from loco_ros.node_helpers import NodeError
from loco_estimator.node import EstimatorNode
from loco_sim.node import SimNode
from loco_pcc.clock import LINK_UP_PERIODS


def test_each_component_gets_only_its_own_ros_args():
    components = parse_components(
        [
            "loco_sim.node:SimNode",
            "--ros-args",
            "-p",
            "scenario:=a.yaml",
            "-r",
            "imu:=imu2",
            "--",
            "loco_estimator.node:EstimatorNode",
            "--ros-args",
            "-p",
            "sync:=latest",
            "--",
        ]
    )
    assert [(name, factory) for name, factory, _ in components] == [
        ("loco_sim", SimNode),
        ("loco_estimator", EstimatorNode),
    ]
    assert components[0][2] == ["--ros-args", "-p", "scenario:=a.yaml", "-r", "imu:=imu2"]
    assert components[1][2] == ["--ros-args", "-p", "sync:=latest"]


def test_a_component_without_ros_args_and_a_last_one_without_terminator():
    components = parse_components(
        ["loco_sim.node:SimNode", "loco_estimator.node:EstimatorNode", "--ros-args", "-p", "sync:=latest"]
    )
    assert components[0][2] == [] and components[1][2] == ["--ros-args", "-p", "sync:=latest"]


@pytest.mark.parametrize("argv", [["loco_sim.node"], ["no_such_module:Node"], ["-p", "x:=1"]])
def test_bad_component_specs_are_node_errors(argv):
    with pytest.raises(NodeError):
        parse_components(argv)


def test_composed_realtime_run_records_every_period(tmp_path):
    """Real time with the sim spin-waiting for its ticks, composed: every period is simulated and
    recorded, and each command answers a published frame (deadline misses are the bench's matter)."""
    from loco_launch.graph import GraphConfig, run_graph

    scenario = short_scenario(tmp_path, 0.5)
    summary = run_graph(
        GraphConfig(scenario=scenario, out=tmp_path / "run", mode="realtime", compose="all"), timeout_s=120
    )
    sim = summary["sim"]
    bag = read_bag(tmp_path / "run" / "bag")
    assert sim["periods"] == 500
    status = bag.topic("sim/status")
    misses = np.array([s.deadline_misses for s in status])
    periods = np.array([s.period for s in status])
    assert misses[-1] == sim["deadline_misses"]  # the summary is the counter it published
    assert np.all(np.diff(misses) >= 0) and np.all(np.diff(misses) <= np.diff(periods))  # at most one a period
    assert sim["stale_commands"] == 0  # one reliable writer: commands come in order
    frames = {int(f.header.stamp.sec) * 10**9 + int(f.header.stamp.nanosec) for f in bag.topic("motor_feedback")}
    commands = bag.topic("torque_command")
    assert len(frames) == 500 and commands
    assert all(int(c.header.stamp.sec) * 10**9 + int(c.header.stamp.nanosec) in frames for c in commands)
    assert all(s.timing_mode == TIMING_CODES["realtime"] for s in status)
    assert sim["invalid_commands"] == 0  # every command that came was fit to apply
    # lock-step until the link is up: period 0's command is applied over period 0, never missed
    assert sim["link_start"]["link_up"] and sim["link_start"]["lockstep_samples"] >= LINK_UP_PERIODS
    first = commands[0]
    assert int(first.header.stamp.sec) * 10**9 + int(first.header.stamp.nanosec) == min(frames)
    truth = read_bag(tmp_path / "run" / "truth").topic("sim/ground_truth")
    assert list(truth[1].torque_command) == list(first.torque_setpoint)
    # the lock-step periods have no deadline, and no latency in the real-time figures
    assert sim["latency_s"]["count"] <= 500 - sim["link_start"]["lockstep_samples"]
