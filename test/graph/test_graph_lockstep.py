"""Lock-step graph runs (real processes): equal to the offline loop, nothing lost, replay."""

from __future__ import annotations

import numpy as np
import pytest

from loco_core.topics import TOPIC_TYPES
from loco_bag.bag import read_bag
from loco_offline.closed_loop import OfflineLoop
from loco_core import messages as m
from loco_core.signals import (
    FAULT_INPUT_NAN,
    STATUS_IMU_INVALID,
    STATUS_MEASUREMENT_REJECTED,
    STATUS_MOTOR_INVALID,
    TIMING_CODES,
)
from loco_sim.faults import OUT_OF_RANGE_SPEED_MPS
from loco_core.scenario import load_scenario

# The graph must equal the offline loop bit for bit: the offline estimators take their IMU
# sample through the Imu message's arithmetic (loco_core.messages.as_received), every other
# field crosses the wire as the same float64.


def _compare_estimates(graph_msgs, reference):
    assert [m.stamp_of(x) for x in graph_msgs] == [e.stamp_ns for e in reference]
    for msg, ref in zip(graph_msgs, reference):
        got = m.estimate_from_msg(msg)
        assert got.status == ref.status, f"status at {ref.stamp_ns}"
        for name in m.ESTIMATE_SCALARS + m.ESTIMATE_AXLES:
            np.testing.assert_array_equal(
                getattr(got, name), getattr(ref, name), err_msg=f"estimate.{name} at {ref.stamp_ns}"
            )


def _compare_commands(graph_msgs, reference):
    assert [m.stamp_of(x) for x in graph_msgs] == [c.stamp_ns for c in reference]
    for msg, ref in zip(graph_msgs, reference):
        got = m.torque_command_from_msg(msg)
        assert (got.mode, got.fault_flags, got.detected_level) == (ref.mode, ref.fault_flags, ref.detected_level)
        np.testing.assert_array_equal(got.torque_setpoint, ref.torque_setpoint)  # bit for bit
        assert got.slip_ratio_reference == ref.slip_ratio_reference


def test_lockstep_equals_offline_closed_loop(lockstep_run):
    scenario_path, out, _ = lockstep_run
    recording = OfflineLoop(load_scenario(scenario_path)).run()
    bag = read_bag(out / "bag")
    assert len(bag.topic("motor_feedback")) == load_scenario(scenario_path).periods
    _compare_estimates(bag.topic("estimate"), recording.estimates["simplified"])
    _compare_commands(bag.topic("torque_command"), recording.commands)
    truth = read_bag(out / "truth").topic("sim/ground_truth")  # the sim's truth bag (loco_sim.truth_log)
    assert "sim/ground_truth" not in bag.messages  # kept off the DDS path
    assert [m.stamp_of(t) for t in truth] == [t.stamp_ns for t in recording.truths]
    for name in m.TRUTH_SCALARS + m.TRUTH_AXLES:
        np.testing.assert_array_equal(
            [getattr(t, name) for t in truth], [getattr(t, name) for t in recording.truths], err_msg=f"truth.{name}"
        )


def test_lockstep_nothing_lost(lockstep_run):
    _, out, summary = lockstep_run
    published: dict[str, int] = {}
    for node in ("loco_sim", "loco_estimator", "loco_slip_control"):
        last = summary["nodes"][node][-1]
        for topic, count in last["published"].items():
            published[topic] = published.get(topic, 0) + count
    recorded = summary["nodes"]["loco_recorder"][-1]["recorded"]
    bag = read_bag(out / "bag")
    for topic in TOPIC_TYPES:
        assert recorded[topic] == published.get(topic, 0), topic
        assert len(bag.messages.get(topic, [])) == published.get(topic, 0), topic
    assert published["motor_feedback"] == published["torque_command"] == published["estimate"] > 0


def test_replay_runs_estimator_and_controller_on_a_recorded_bag(lockstep_run, tmp_path):
    """Replaying the graph's own bag gives the same estimates and commands (same inputs, same cores)."""
    from loco_launch.graph import GraphConfig, run_graph

    _, out, first = lockstep_run
    original = read_bag(out / "bag")
    compose = first["compose"]
    summary = run_graph(
        GraphConfig(scenario=None, out=tmp_path / "replay", replay=out / "bag", compose=compose), timeout_s=120
    )
    assert summary["sim"]["replay"] is True
    replayed = read_bag(tmp_path / "replay" / "bag")
    for topic in ("motor_feedback", "imu", "radar/ground_speed"):
        assert len(replayed.topic(topic)) == len(original.topic(topic)), topic
    recorded_truth = read_bag(out / "truth").topic("sim/ground_truth")  # republished from the truth bag
    assert [m.stamp_of(t) for t in replayed.topic("sim/ground_truth")] == [m.stamp_of(t) for t in recorded_truth]
    ref_estimates = [m.estimate_from_msg(x) for x in original.topic("estimate")]
    ref_commands = [m.torque_command_from_msg(x) for x in original.topic("torque_command")]
    _compare_estimates(replayed.topic("estimate"), ref_estimates)
    _compare_commands(replayed.topic("torque_command"), ref_commands)
    assert all(s.timing_mode == TIMING_CODES["replay"] for s in replayed.topic("sim/status"))


@pytest.mark.parametrize("fault", ["motor_nan", "imu_nan", "radar_out_of_range"])
def test_bad_sensor_values_never_reach_a_torque_command(tmp_path, fault):
    """A sensor fault acts in the graph exactly as offline (loco_sim.faults), and no command carries it."""
    from graph_helpers import short_scenario
    from loco_launch.graph import GraphConfig, run_graph
    from loco_core.traction import torque_setpoint
    from loco_sim.faults import SensorFault

    scenario = short_scenario(tmp_path, 0.3)
    run_graph(
        GraphConfig(
            scenario=scenario,
            out=tmp_path / "run",
            sim_params={"fault": fault, "fault_start_s": 0.1, "fault_end_s": 0.2},
        ),
        timeout_s=120,
    )
    bag = read_bag(tmp_path / "run" / "bag")
    commands = bag.topic("torque_command")
    assert len(commands) == 300
    offline = OfflineLoop(load_scenario(scenario), fault=SensorFault(fault, 0.1, 0.2)).run()
    _compare_estimates(bag.topic("estimate"), offline.estimates["simplified"])
    _compare_commands(commands, offline.commands)
    torque = np.array([c.torque_setpoint for c in commands])
    assert np.all(np.isfinite(torque))
    assert np.all(torque >= 0.0)
    params = load_scenario(scenario).parameters()
    ceiling = torque_setpoint(8, np.zeros(4), params.traction, params.geometry)  # tractive-effort curve at rest
    assert np.all(torque <= ceiling + 1e-9)
    flags = np.array([e.status for e in bag.topic("estimate")])
    window = slice(100, 200)
    if fault == "motor_nan":
        assert np.all(flags[window] & STATUS_MOTOR_INVALID)
        assert all(c.fault_flags & FAULT_INPUT_NAN for c in commands[100:200])
    elif fault == "imu_nan":
        assert np.all(flags[window] & STATUS_IMU_INVALID)
        assert not np.any(flags[:100] & STATUS_IMU_INVALID)
    else:
        radar = np.array([r.twist.twist.linear.x for r in bag.topic("radar/ground_speed")])
        stamps = np.array([m.stamp_of(r) for r in bag.topic("radar/ground_speed")]) * 1e-9
        in_window = (stamps >= 0.1 - 1e-9) & (stamps < 0.2 - 1e-9)
        assert in_window.any() and np.all(radar[in_window] == OUT_OF_RANGE_SPEED_MPS)
        assert np.all(radar[~in_window] < 10.0)  # the train runs at 1.39 m/s
        assert np.all(flags[window] & STATUS_MEASUREMENT_REJECTED)  # the innovation gate keeps it out
        assert not np.any(flags[:100] & STATUS_MEASUREMENT_REJECTED)
        v_hat = np.array([e.velocity for e in bag.topic("estimate")])
        v = np.array([t.velocity for t in read_bag(tmp_path / "run" / "truth").topic("sim/ground_truth")])
        assert np.max(np.abs(v_hat - v)) < 0.05  # radar noise 0.1 m/s, filtered


@pytest.mark.parametrize("lockstep_run", ["all"], indirect=True, ids=["composed"])
def test_an_out_of_range_notch_through_the_sim_node_never_raises_the_torque(lockstep_run, tmp_path):
    """A notch of 255 (say, from a cab or PCC bridge that does not check it) reaches the controller through
    the sim node's replay: the last valid notch holds, so every command is the original one, flagged."""
    import shutil

    from loco_launch.graph import GraphConfig, run_graph
    from loco_core.signals import FAULT_INPUT_OUT_OF_RANGE
    from loco_bag.bag import BagWriter, read_raw

    _, out, _ = lockstep_run
    run = tmp_path / "bad_notch"
    run.mkdir()
    shutil.copytree(out / "truth", run / "truth")
    stamps = [log_ns for _, log_ns, _ in read_raw(out / "bag", ("motor_feedback",))]
    bad_at = stamps[len(stamps) // 2]
    with BagWriter(run / "bag") as bag:
        for topic, log_ns, raw in read_raw(out / "bag"):
            if topic == "motor_feedback" and log_ns == bad_at:
                bag.write("notch", bad_at, m.notch_msg(bag.types, bad_at, 255))
            bag.write_raw(topic, log_ns, raw)
    run_graph(GraphConfig(scenario=None, out=tmp_path / "replay", replay=run / "bag", compose="all"), timeout_s=120)
    original = [m.torque_command_from_msg(x) for x in read_bag(out / "bag").topic("torque_command")]
    replayed = [m.torque_command_from_msg(x) for x in read_bag(tmp_path / "replay" / "bag").topic("torque_command")]
    assert [c.stamp_ns for c in replayed] == [c.stamp_ns for c in original]
    for got, ref in zip(replayed, original):
        np.testing.assert_array_equal(got.torque_setpoint, ref.torque_setpoint)
        assert bool(got.fault_flags & FAULT_INPUT_OUT_OF_RANGE) == (got.stamp_ns >= bad_at)


def test_every_process_reports_its_cpu_time_while_it_spun(lockstep_run):
    _, _, summary = lockstep_run
    cpu = [line for lines in summary["nodes"].values() for line in lines if line.get("event") == "cpu"]
    assert sorted(n for line in cpu for n in line["nodes"]) == [
        "loco_estimator",
        "loco_recorder",
        "loco_sim",
        "loco_slip_control",
    ]  # each process once
    for line in cpu:
        assert 0.0 < line["cpu_s"] and 0.0 < line["spin_wall_s"]


@pytest.mark.parametrize("estimator", ["none", "both"], ids=["no_estimator", "both_estimators"])
def test_every_estimator_layout_runs_and_equals_offline(tmp_path, estimator):
    """The seed's Section 3.8 runs open loop without an estimator (the graph then has no estimator node and the
    controller steps on each motor frame), Section 4.8 runs both estimators (`estimate/full` read by the recorder
    alone): both start, and equal the offline loop."""
    from graph_helpers import short_scenario
    from loco_launch.graph import GraphConfig, run_graph

    scenario_path = short_scenario(tmp_path, 0.2, estimator={"kind": estimator, "model_error": 0.02})
    out = tmp_path / "run"
    summary = run_graph(GraphConfig(scenario=scenario_path, out=out, mode="lockstep"), timeout_s=120)
    assert ("loco_estimator" in summary["nodes"]) == (estimator != "none")
    recording = OfflineLoop(load_scenario(scenario_path)).run()
    bag = read_bag(out / "bag")
    _compare_commands(bag.topic("torque_command"), recording.commands)
    if estimator == "both":
        _compare_estimates(bag.topic("estimate"), recording.estimates["simplified"])
        _compare_estimates(bag.topic("estimate/full"), recording.estimates["full"])
    else:
        assert recording.estimates == {} and not bag.messages.get("estimate")
