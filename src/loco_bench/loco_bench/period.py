"""`loco bench period`: what one PCC period costs, piece by piece, against the measured loop.

The cost model of the 1 kHz loop, measured in one process over the first periods of sec5_6:
- cores: the sim (measure, truth, step), the estimator step, the controller step, the PCC
  supervisor (receive, close_period);
- messages, per topic: building the message (loco_core.messages) and its CDR (to_cdr), the
  rclpy publish of those bytes, the subscriber's decode (from_cdr), and the executor's
  dispatch of one sample to an in-process subscription (publish -> callback, EventsExecutor);
- the recorder's write of one sample (BagWriter.write_raw), /clock and sim/status.
The modelled period adds them up as the composed graph runs them (the sim publishes four
samples, the estimator one, the controller one; the estimator takes three, the controller two,
the sim one, the recorder six); the same run's lock-step composed graph gives the measured
period beside it, so the remainder (executor, Python glue) is measured, not guessed.
"""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from loco_core import messages as m
from loco_core.params import CONFIG_DIR
from loco_core.scenario import load_scenario
from loco_core.signals import Estimate

PERIODS = 2000
REPEAT_MESSAGES = 2000


def _median_us(samples_ns: list[int]) -> float:
    return statistics.median(samples_ns) * 1e-3


def _time(fn: Callable[[], Any], n: int) -> float:
    clock, costs = time.perf_counter_ns, []
    for _ in range(n):
        t0 = clock()
        fn()
        costs.append(clock() - t0)
    return _median_us(costs)


def cores(periods: int) -> tuple[dict[str, float], list[tuple[str, Any]], Any]:
    """Median µs per period of each core over the closed loop; the last period's messages (for the message costs)."""
    from loco_offline.closed_loop import OfflineLoop

    scenario = dataclasses.replace(load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml"), duration_s=periods / 1000.0)
    loop = OfflineLoop(scenario)
    sim, estimator, controller, pcc = loop.sim, next(iter(loop.estimators.values())), loop.controller, loop.pcc
    g = loop.params.environment.g
    clock = time.perf_counter_ns
    costs: dict[str, list[int]] = {"sim": [], "estimator": [], "controller": [], "pcc": []}
    meas = estimate = command = truth = None
    while not sim.finished:
        t0 = clock()
        meas, truth = sim.measure(), sim.truth()
        t1 = clock()
        estimate = estimator.step(m.as_received(meas, g))
        t2 = clock()
        command = controller.step(estimate, meas.motor_velocity, meas.motor_torque, sim.notch())
        t3 = clock()
        pcc.receive(command.stamp_ns, command.torque_setpoint, meas.stamp_ns)
        applied = pcc.close_period(meas.stamp_ns)
        t4 = clock()
        sim.step(applied.torque, fallback=applied.fallback)
        t5 = clock()
        costs["sim"].append(t1 - t0 + t5 - t4)
        costs["estimator"].append(t2 - t1)
        costs["controller"].append(t3 - t2)
        costs["pcc"].append(t4 - t3)
    samples = [
        ("motor_feedback", meas),
        ("imu", meas),
        ("radar/ground_speed", meas),
        ("sim/ground_truth", truth),
        ("estimate", estimate),
        ("torque_command", command),
    ]
    return {name: _median_us(c) for name, c in costs.items()}, samples, loop.params


def _build(topic: str, value: Any, types, g: float, reuse: Any = None):
    if topic == "motor_feedback":
        return m.motor_feedback_msg(types, value, reuse=reuse)
    if topic == "imu":
        return m.imu_msg(types, value, g, reuse=reuse)
    if topic == "radar/ground_speed":
        return m.radar_msg(types, value.radar_speed, value.stamp_ns, 0.01, reuse=reuse)
    if topic == "sim/ground_truth":
        return m.ground_truth_msg(types, value, reuse=reuse)
    if topic == "estimate":
        return m.estimate_msg(types, value if isinstance(value, Estimate) else Estimate(0), reuse=reuse)
    return m.torque_command_msg(types, value, reuse=reuse)


def messages(samples, g: float, n: int) -> dict[str, dict[str, float]]:
    """Per topic: build + CDR, rclpy publish of the bytes, decode, and in-process dispatch (µs)."""
    import rclpy
    from rclpy.context import Context

    from loco_core.topics import TOPIC_TYPES
    from loco_ros import node_helpers as rc
    from loco_bag.cdr import from_cdr, to_cdr, wire_types
    from loco_ros.process import make_executor

    from domain_coordinator import domain_id

    out: dict[str, dict[str, float]] = {}
    with domain_id() as domain:
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        try:
            node = rclpy.create_node("bench_period", context=context)
            executor = make_executor(context)
            executor.add_node(node)
            for topic, value in samples:
                type_name = TOPIC_TYPES[topic]
                msg = _build(topic, value, wire_types, g)
                data = to_cdr(msg)
                build = _time(lambda: to_cdr(_build(topic, value, wire_types, g, reuse=msg)), n)
                decode = _time(lambda: from_cdr(data, type_name), n)
                pub = rc.publisher(node, type_name, f"bench/{topic}")
                got: list[int] = []
                rc.subscription(
                    node, type_name, f"bench/{topic}", lambda raw: got.append(time.perf_counter_ns()), raw=True
                )
                deadline = time.monotonic() + 5.0
                while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.01)
                dispatch = []
                publish = []
                for _ in range(n):
                    t0 = time.perf_counter_ns()
                    pub.publish(data)
                    t1 = time.perf_counter_ns()
                    before = len(got)
                    while len(got) == before:
                        executor.spin_once(timeout_sec=0.1)
                    publish.append(t1 - t0)
                    dispatch.append(got[-1] - t1)
                out[topic] = {
                    "build_and_cdr_us": build,
                    "publish_us": _median_us(publish),
                    "dispatch_us": _median_us(dispatch),
                    "decode_us": decode,
                    "bytes": len(data),
                }
            node.destroy_node()
        finally:
            context.try_shutdown()
    return out


def recorder_write(samples, g: float, n: int) -> float:
    from loco_bag.bag import BagWriter
    from loco_bag.cdr import to_cdr, wire_types

    topic, value = samples[0]
    data = to_cdr(_build(topic, value, wire_types, g))
    with tempfile.TemporaryDirectory(prefix="loco-bench-period-") as tmp:
        with BagWriter(Path(tmp) / "bag") as bag:
            return _time(lambda: bag.write_raw(topic, 0, data), n)


def lockstep_composed(periods: int) -> float:
    """Measured µs per period of the composed lock-step graph (recorder apart), same scenario."""
    from loco_bench.graph import _scenario, graph_run

    with tempfile.TemporaryDirectory(prefix="loco-bench-period-") as tmp:
        scenario = _scenario(Path(tmp), periods / 1000.0)
        result = graph_run(scenario, Path(tmp) / "run", "lockstep", "all")
    return 1e6 / result["periods_per_s"]


def run(args) -> dict[str, Any]:
    periods = 300 if getattr(args, "quick", False) else PERIODS
    n = 200 if getattr(args, "quick", False) else REPEAT_MESSAGES
    core_us, samples, params = cores(periods)
    g = params.environment.g
    msg_us = messages(samples, g, n)
    record_us = recorder_write(samples, g, n)
    sim_out = ("motor_feedback", "imu", "radar/ground_speed", "sim/ground_truth")
    takes = {
        "estimator": ("motor_feedback", "imu", "radar/ground_speed"),
        "controller": ("motor_feedback", "estimate"),
        "sim": ("torque_command",),
    }
    radar_share = 0.1  # the radar samples at 100 Hz in sec5_6
    weight = {topic: (radar_share if topic == "radar/ground_speed" else 1.0) for topic in msg_us}
    publishing = sum(
        weight[t] * (msg_us[t]["build_and_cdr_us"] + msg_us[t]["publish_us"])
        for t in (*sim_out, "estimate", "torque_command")
    )
    taking = sum(
        weight[t] * (msg_us[t]["decode_us"] + msg_us[t]["dispatch_us"]) for side in takes.values() for t in side
    )
    recording = sum(weight[t] * record_us for t in (*sim_out, "estimate", "torque_command"))
    modelled = sum(core_us.values()) + publishing + taking
    measured = lockstep_composed(periods)
    return {
        "scenario": "sec5_6",
        "periods": periods,
        "cores_us": core_us,
        "messages_us": msg_us,
        "recorder_write_us": record_us,
        "model_us_per_period": {
            "cores": sum(core_us.values()),
            "publish": publishing,
            "take_and_dispatch": taking,
            "sum": modelled,
            "recorder_process": recording,
        },
        "measured_lockstep_composed_us_per_period": measured,
        "unexplained_us_per_period": measured - modelled,
        "notes": "medians; dispatch = publish returned -> raw callback ran in the same process (EventsExecutor); "
        "the recorder runs in its own process, so its cost is beside the loop, not in it",
    }
