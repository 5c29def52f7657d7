"""`loco bench graph`: the node graph against a two-process rclpy floor.

- floor: ping-pong of one motor-feedback-sized message (sensor_msgs/JointState, four motors)
  between this process and a child process, per executor: round trips/s, latency p50/p99;
- lock-step throughput of the whole graph (sim, estimator, controller, recorder) over sec5_6
  in PCC periods/s, one process per node (per executor) and composed (sim, estimator and
  controller in one loco_ros.container, the recorder apart), and its ratio to the
  hop-adjusted floor: a loop period has three hops (sim -> estimator -> controller -> sim),
  a round trip two, so the floor's periods/s = round trips/s * 2/3;
- real time at the scenario's PCC rate (1 kHz) for 60 s with the EventsExecutor, one
  process per node and composed: deadline-miss rate, sensor-to-command latency
  p50/p99/max (sim side: motor_feedback published -> matching torque_command received).

Run the pong side alone: python -m loco_bench.graph pong EXECUTOR
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from loco_core.params import CONFIG_DIR

SEC5_6 = CONFIG_DIR / "scenarios" / "sec5_6.yaml"
FLOOR_EXECUTORS = ("single_threaded", "events")
"""The floor's executors: rclpy's SingleThreadedExecutor beside the EventsExecutor every node runs (why it does)."""
PING_ROUND_TRIPS = 5000
PING_WARMUP = 200


def _executor(kind: str, context=None):
    from loco_ros.process import make_executor

    if kind == "events":
        return make_executor(context)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


def _pong(executor_kind: str) -> int:
    import rclpy

    from loco_ros import node_helpers as rc
    from loco_ros.process import spin

    rclpy.init()
    node = rclpy.create_node("bench_pong")
    pub = rc.publisher(node, "sensor_msgs/msg/JointState", "bench/pong")
    rc.subscription(node, "sensor_msgs/msg/JointState", "bench/ping", pub.publish)
    executor = _executor(executor_kind)
    executor.add_node(node)
    try:
        spin(executor, node.context)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def ping_pong(executor_kind: str, domain: int, round_trips: int) -> dict[str, Any]:
    import rclpy
    from rclpy.context import Context

    from loco_ros import node_helpers as rc
    from loco_ros.node_helpers import rclpy_types
    from loco_core import messages as m
    from loco_core.signals import Measurements

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    child = subprocess.Popen([sys.executable, "-m", "loco_bench.graph", "pong", executor_kind], env=env)
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    try:
        node = rclpy.create_node("bench_ping", context=context)
        executor = _executor(executor_kind, context)
        got: list[int] = []
        pub = rc.publisher(node, "sensor_msgs/msg/JointState", "bench/ping")
        sub = rc.subscription(node, "sensor_msgs/msg/JointState", "bench/pong", lambda msg: got.append(1))
        executor.add_node(node)
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1:
            executor.spin_once(timeout_sec=0.01)
            if time.monotonic() > deadline:
                raise RuntimeError("ping-pong: no match in 30 s")
        time.sleep(0.3)
        msg = m.motor_feedback_msg(
            rclpy_types, Measurements(stamp_ns=0, motor_velocity=np.ones(4), motor_torque=np.ones(4))
        )
        rtt = []
        for i in range(round_trips + PING_WARMUP):
            expected = len(got) + 1
            t0 = time.perf_counter_ns()
            pub.publish(msg)
            while len(got) < expected:
                executor.spin_once(timeout_sec=1.0)
            if i >= PING_WARMUP:
                rtt.append(time.perf_counter_ns() - t0)
        lat = np.array(rtt) * 1e-9
        executor.shutdown()
        node.destroy_node()
        return {
            "round_trips": len(rtt),
            "round_trips_per_s": float(len(lat) / lat.sum()),
            "latency_p50_s": float(np.percentile(lat, 50)),
            "latency_p99_s": float(np.percentile(lat, 99)),
            "message": "sensor_msgs/JointState, 4 motors",
        }
    finally:
        context.try_shutdown()
        child.terminate()
        child.wait(10)


def _scenario(directory: Path, duration_s: float | None, **changes: Any) -> Path:
    import yaml

    data = yaml.safe_load(SEC5_6.read_text())
    if duration_s is not None:
        data["duration_s"] = float(duration_s)
    data.update(changes)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "sec5_6_bench.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def cpu_per_period(result: dict[str, Any], periods: int, period_s: float) -> dict[str, dict[str, float]]:
    """Per process of a run_graph result: its CPU time (all threads) while it spun, per PCC period, and as a
    fraction of the period. CPU time is what a loaded machine does not inflate the way it inflates wall time;
    it includes the wait for the first period (little for an event-driven process, all of it for one that
    spins)."""
    figures = {}
    for process, lines in result["nodes"].items():
        for line in lines:
            if line.get("event") == "cpu" and periods:
                per_period = line["cpu_s"] / periods
                figures[process] = {
                    "cpu_s": line["cpu_s"],
                    "per_period_s": per_period,
                    "of_period": per_period / period_s,
                    "of_wall": line["cpu_s"] / line["spin_wall_s"] if line["spin_wall_s"] else None,
                }
    return figures


def graph_run(scenario: Path, out: Path, mode: str, compose: str = "none") -> dict[str, Any]:
    from loco_launch.graph import GraphConfig, run_graph

    result = run_graph(GraphConfig(scenario=scenario, out=out, mode=mode, compose=compose))
    sim = result["sim"]
    out_dict = {
        "periods": sim["periods"],
        "wall_s": sim["wall_s"],
        "periods_per_s": sim["periods_per_s"],
        "latency_s": sim["latency_s"],
        "cpu_per_period": cpu_per_period(result, sim["periods"], 1.0 / sim.get("pcc_rate_hz", 1000.0)),
    }
    if mode == "realtime":
        out_dict.update(
            deadline_misses=sim["deadline_misses"],
            deadline_miss_rate=sim["deadline_misses"] / max(1, sim["periods"]),
            fallback_periods=sim["fallback_periods"],
            tick_overruns=sim["tick_overruns"],
        )
    return out_dict


def run(args) -> dict[str, Any]:
    from domain_coordinator import domain_id

    quick = bool(getattr(args, "quick", False))
    duration = getattr(args, "duration", None)
    lockstep_s = 1.0 if quick else duration
    realtime_s = 3.0 if quick else (duration or 60.0)
    round_trips = 500 if quick else PING_ROUND_TRIPS
    results: dict[str, Any] = {"floor": {}, "lockstep": {}, "hop_adjusted_ratio": {}, "realtime": {}}
    runs = [("process_per_node/events", "events", "none"), ("composed/events", "events", "all")]
    with tempfile.TemporaryDirectory(prefix="loco-bench-graph-") as tmp:
        tmp_path = Path(tmp)
        with domain_id() as domain:
            for kind in FLOOR_EXECUTORS:
                results["floor"][kind] = ping_pong(kind, domain, round_trips)
        scenario = _scenario(tmp_path, lockstep_s)
        for label, kind, compose in runs:
            lock = graph_run(scenario, tmp_path / f"lockstep_{label.replace('/', '_')}", "lockstep", compose)
            results["lockstep"][label] = lock
            floor_periods = results["floor"][kind]["round_trips_per_s"] * 2.0 / 3.0
            results["hop_adjusted_ratio"][label] = {
                "floor_periods_per_s": floor_periods,
                "ratio": lock["periods_per_s"] / floor_periods,
            }
        rt_scenario = _scenario(tmp_path / "realtime", realtime_s)
        for label, compose in (("process_per_node/events", "none"), ("composed/events", "all")):
            results["realtime"][label] = {
                "duration_s": realtime_s,
                "pcc_rate_hz": 1000.0,
                **graph_run(rt_scenario, tmp_path / f"realtime_{label.replace('/', '_')}", "realtime", compose),
            }
        # The same graph, composed, at half the PCC rate: where real time has the most slack
        half_rate = _scenario(tmp_path / "realtime_500hz", realtime_s, pcc_rate_hz=500.0)
        results["realtime"]["composed/events/500Hz"] = {
            "duration_s": realtime_s,
            "pcc_rate_hz": 500.0,
            **graph_run(half_rate, tmp_path / "realtime_composed_500hz", "realtime", "all"),
        }
    results["notes"] = (
        "lock-step includes the recorder (its own process in every variant); the period cost "
        "includes the simulator, estimator and controller cores; composed = loco_ros.container "
        "with sim, estimator and controller (loco run --compose all)"
    )
    return results


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "pong":
        sys.exit(_pong(sys.argv[2]))
    print("usage: python -m loco_bench.graph pong EXECUTOR", file=sys.stderr)
    sys.exit(2)
