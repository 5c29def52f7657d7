"""Real-time runs with faults, and user errors of the node processes (one line, non-zero exit)."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from graph_helpers import ROOT, short_scenario
from loco_bag.bag import read_bag
from loco_launch.graph import Graph, GraphConfig, run_graph
from loco_core.signals import SIM_FALLBACK_TORQUE, STATUS_RADAR_STALE
from loco_core.traction import torque_setpoint
from loco_core.scenario import load_scenario


FALLBACK_PERIODS = 10


def test_controller_killed_in_realtime_sim_falls_back(tmp_path):
    scenario = short_scenario(tmp_path, 2.0)
    config = GraphConfig(
        scenario=scenario, out=tmp_path / "run", mode="realtime", sim_params={"fallback_periods": FALLBACK_PERIODS}
    )
    with Graph(config) as graph:
        sim_log = graph.nodes["loco_sim"].err_path
        deadline = time.monotonic() + 60
        while "graph connected" not in sim_log.read_text() and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.8)  # ~800 periods of real time
        graph.nodes["loco_slip_control"].process.kill()
        finished = graph.wait_finished(60, ignore=("loco_slip_control",))
        codes = graph.stop()
    assert codes["loco_recorder"] == 0 and codes["loco_sim"] == 0
    assert finished["fallback_entries"] >= 1
    bag = read_bag(tmp_path / "run" / "bag")  # still readable
    truth = read_bag(tmp_path / "run" / "truth").topic("sim/ground_truth")  # written when the sim stops
    commands = bag.topic("torque_command")
    stamps = [t.header.stamp.sec * 10**9 + t.header.stamp.nanosec for t in truth]
    last_command = max(c.header.stamp.sec * 10**9 + c.header.stamp.nanosec for c in commands)
    flagged = [s for s, t in zip(stamps, truth) if t.sim_flags & SIM_FALLBACK_TORQUE and s > last_command]
    assert flagged, "no fallback flagged after the controller died"
    period_ns = 10**6
    # the command for period k is applied at tick k+1; fallback after FALLBACK_PERIODS misses in a row,
    # flagged in the truth sample one period later
    assert (flagged[0] - last_command) // period_ns <= FALLBACK_PERIODS + 2
    applied = np.array([t.torque_command for t in truth])
    assert np.all(np.isfinite(applied))
    assert np.all(applied[-1] <= applied[stamps.index(flagged[0])] + 1e-9)  # ramping down, never up
    status = bag.topic("sim/status")
    assert status[-1].fallback_active


def test_radar_silent_one_second_is_flagged_and_control_stays_bounded(tmp_path):
    # Composed: one process per node may not keep 1 kHz real time on a small machine, and an
    # overloaded estimator with depth-1 inputs may pair a new frame with an older radar sample
    # (rightly flagged stale), which is not the fault this test injects.
    scenario = short_scenario(tmp_path, 1.8)
    run_graph(
        GraphConfig(
            scenario=scenario,
            out=tmp_path / "run",
            mode="realtime",
            compose="all",
            sim_params={"fault": "radar_silent", "fault_start_s": 0.4, "fault_end_s": 1.4},
        ),
        timeout_s=120,
    )
    bag = read_bag(tmp_path / "run" / "bag")
    radar_stamps = np.array(
        [r.header.stamp.sec + 1e-9 * r.header.stamp.nanosec for r in bag.topic("radar/ground_speed")]
    )
    assert not np.any((radar_stamps >= 0.4) & (radar_stamps < 1.4 - 1e-9))
    estimates = bag.topic("estimate")
    t = np.array([e.header.stamp.sec + 1e-9 * e.header.stamp.nanosec for e in estimates])
    stale = np.array([bool(e.status & STATUS_RADAR_STALE) for e in estimates])
    silent = (t > 0.4 + 0.1 + 0.01) & (t < 1.4)  # radar_timeout_s = 0.1 s after the last sample
    assert silent.sum() > 500 and np.all(stale[silent])
    assert not np.any(stale[t < 0.4])
    torque = np.array([c.torque_setpoint for c in bag.topic("torque_command")])
    params = load_scenario(scenario).parameters()
    assert np.all(np.isfinite(torque)) and np.all(torque >= 0.0)
    assert np.all(torque <= torque_setpoint(8, np.zeros(4), params.traction, params.geometry) + 1e-9)


def _node(module: str, *ros_args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", module, "--ros-args", *ros_args], capture_output=True, text=True, timeout=60, cwd=ROOT
    )


@pytest.mark.parametrize("module", ["loco_sim.node", "loco_estimator.node", "loco_slip_control.node"])
def test_missing_params_file_is_one_line_and_nonzero(module, tmp_path):
    result = _node(module, "--params-file", str(tmp_path / "nope.yaml"))
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "nope.yaml" in lines[0] and "Traceback" not in result.stderr, result.stderr


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["-p", "fallback_periods:=0"], "fallback_periods"),
        (["-p", "timing_mode:=fast"], "timing_mode"),
        (["-p", "scenario:=/nonexistent.yaml"], "no such file"),
        (["-p", "fallback_ramp_s:=abc"], "fallback_ramp_s"),
        (["-p", "clock_rate_hz:=0.0"], "clock_rate_hz"),
        (["-p", "spin_wiat:=false"], "parameter spin_wiat: loco_sim has no such parameter (its parameters: "),
    ],
)
def test_bad_sim_parameter_is_one_line_and_nonzero(args, words):
    result = _node("loco_sim.node", "--params-file", str(ROOT / "config" / "loco_sim.yaml"), *args)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in result.stderr, result.stderr


def test_a_misspelt_key_in_a_params_file_is_one_line_and_nonzero(tmp_path):
    params = tmp_path / "controller.yaml"  # ROS 2 alone would keep the default and say nothing
    params.write_text("loco_slip_control:\n  ros__parameters:\n    start_timout_s: 5.0\n")
    result = _node("loco_slip_control.node", "--params-file", str(params))
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "parameter start_timout_s: loco_slip_control has no such parameter" in lines[0]
    assert "start_timeout_s" in lines[0] and "Traceback" not in result.stderr, result.stderr


def _container(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "loco_ros.container", *argv], capture_output=True, text=True, timeout=60, cwd=ROOT
    )


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        ([], "no components"),
        (["loco_sim.node:NoSuchNode"], "no such module or class"),
        (["--ros-args"], "expected a component"),
    ],
)
def test_container_bad_component_is_one_line(argv, words):
    result = _container(*argv)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("loco_container: error:") and words in lines[0], result.stderr


def test_container_bad_parameter_names_the_node(tmp_path):
    """A component's bad parameter stops the container with one line naming that node."""
    result = _container(
        "loco_slip_control.node:ControllerNode",
        "--ros-args",
        "--params-file",
        str(ROOT / "config" / "loco_slip_control.yaml"),
        "--",
        "loco_sim.node:SimNode",
        "--ros-args",
        "--params-file",
        str(ROOT / "config" / "loco_sim.yaml"),
        "-p",
        "fallback_periods:=0",
        "--",
    )
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("loco_sim: error:") and "fallback_periods" in lines[0], result.stderr


def test_loco_run_with_a_bad_scenario_is_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\n")
    result = subprocess.run(
        [sys.executable, "-m", "loco_cli.main", "run", str(bad), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1 and "loco: error:" in result.stderr


def test_a_dead_recorder_is_reported_with_how_to_recover_its_bag(tmp_path):
    from loco_launch.graph import RECORDER, Graph, GraphConfig, NodeProcess

    graph = Graph(GraphConfig(scenario=None, out=tmp_path))
    (tmp_path / "bag").mkdir()
    node = NodeProcess(RECORDER, ["python", "-m", "loco_ros.recorder"], tmp_path, returncode=-9)
    assert graph.describe_failure(node) == (
        f"loco_recorder exited with code -9: (no stderr); the bag up to the "
        f"recorder's last flush: `loco bag reindex {tmp_path / 'bag'}` "
        f"(or `loco report`)"
    )
    other = NodeProcess("loco_estimator", ["python", "-m", "loco_estimator.node"], tmp_path, returncode=1)
    assert graph.describe_failure(other) == "loco_estimator exited with code 1: (no stderr)"
