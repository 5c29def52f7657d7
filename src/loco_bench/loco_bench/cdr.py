"""`loco bench cdr`: the generated CDR codecs (loco_bag.cdr_codegen) against rosbags' serialiser, on the messages a
PCC period carries, side by side in one process: encode and decode, µs per message (median of rounds).

Every period each node encodes what it publishes and decodes what it takes (six samples round the loop, and
the recorder's), so these costs are per period; the generated codec is kept only if it is the cheaper one.
"""

from __future__ import annotations

import statistics
import time
from typing import Any, Callable

import numpy as np

from loco_core import messages as m
from loco_core.signals import Estimate, Measurements, TorqueCommand
from loco_bag.cdr import _codec, wire_types
from loco_bag.typestore import shared_typestore

ROUNDS = 7
MESSAGES_PER_ROUND = 2000


def _period_messages() -> dict[str, Any]:
    """One message of each per-period type, with the values a run has (four axles, stamps, covariances)."""
    t = wire_types
    sample = Measurements(
        stamp_ns=1_234_567_890,
        motor_velocity=np.full(4, 300.0),
        motor_torque=np.full(4, 2500.0),
        radar_speed=10.0,
        radar_stamp_ns=1_234_567_890,
        pitch=0.01,
        pitch_rate=0.001,
        acceleration=0.2,
    )
    estimate = Estimate(stamp_ns=1_234_567_890, velocity=10.0, slip_ratio=np.full(4, 0.01))
    return {
        "motor_feedback (sensor_msgs/JointState)": m.motor_feedback_msg(t, sample),
        "radar/ground_speed (geometry_msgs/TwistWithCovarianceStamped)": m.radar_msg(t, 10.0, 1_234_567_890, 0.01),
        "imu (sensor_msgs/Imu)": m.imu_msg(t, sample, 9.81, 1e-6, 1e-6, 1e-4),
        "estimate (loco_msgs/Estimate)": m.estimate_msg(t, estimate, "simplified"),
        "torque_command (loco_msgs/TorqueCommand)": m.torque_command_msg(t, TorqueCommand(stamp_ns=1_234_567_890)),
    }


def _per_message_us(work: Callable[[], object]) -> float:
    """Median over ROUNDS of the cost of one call, µs."""
    work()
    costs = []
    for _ in range(ROUNDS):
        started = time.perf_counter_ns()
        for _ in range(MESSAGES_PER_ROUND):
            work()
        costs.append((time.perf_counter_ns() - started) / MESSAGES_PER_ROUND * 1e-3)
    return statistics.median(costs)


def run(args) -> dict[str, Any]:
    store = shared_typestore()
    results: dict[str, Any] = {}
    for label, msg in _period_messages().items():
        name = msg.__msgtype__
        generated = _codec(name)
        data = bytes(store.serialize_cdr(msg, name))
        row: dict[str, Any] = {
            "rosbags_encode_us": _per_message_us(lambda: store.serialize_cdr(msg, name)),
            "rosbags_decode_us": _per_message_us(lambda: store.deserialize_cdr(data, name)),
        }
        if generated is not None:
            encode, decode = generated
            assert encode(msg) == data, f"{name}: the generated encoder's bytes differ from rosbags'"
            row["generated_encode_us"] = _per_message_us(lambda: encode(msg))
            row["generated_decode_us"] = _per_message_us(lambda: decode(data))
            row["encode_ratio"] = row["rosbags_encode_us"] / row["generated_encode_us"]
            row["decode_ratio"] = row["rosbags_decode_us"] / row["generated_decode_us"]
        results[label] = row
    return {
        "messages": results,
        "bytes_equal": True,
        "notes": "ratio = rosbags' cost over the generated codec's, same message, same process",
    }
