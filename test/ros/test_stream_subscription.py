"""loco_ros.node_helpers.stream_subscription: raw CDR decoded with rosbags; bad payloads dropped, not fatal."""

from __future__ import annotations

import numpy as np

from loco_ros import node_helpers as rc
from loco_bag.cdr import to_cdr, wire_types
from loco_core import messages as m
from loco_core.signals import Measurements


def _node_and_inputs(context):
    import rclpy

    node = rclpy.create_node("stream_subscription_test", context=context)
    received = []
    sub = rc.stream_subscription(node, "sensor_msgs/msg/JointState", "motor_feedback", received.append)
    return node, sub.callback, received


def test_a_sample_arrives_decoded_with_the_rclpy_field_names(rclpy_context):
    node, deliver, received = _node_and_inputs(rclpy_context)
    sample = Measurements(
        stamp_ns=1_500_000_000,
        motor_velocity=np.array([1.0, 2.0, 3.0, 4.0]),
        motor_torque=np.array([10.0, 20.0, 30.0, 40.0]),
    )
    deliver(to_cdr(m.motor_feedback_msg(wire_types, sample)))
    assert len(received) == 1
    velocity, effort = m.motor_feedback_arrays(received[0])
    assert m.stamp_of(received[0]) == sample.stamp_ns and list(received[0].name) == m.MOTOR_NAMES
    np.testing.assert_array_equal(velocity, sample.motor_velocity)
    np.testing.assert_array_equal(effort, sample.motor_torque)
    node.destroy_node()


def test_an_undecodable_payload_is_dropped_and_counted(rclpy_context):
    node, deliver, received = _node_and_inputs(rclpy_context)
    deliver(b"\x00\x01\x00\x00\x07")  # a CDR header and one stray byte
    deliver(None)  # a sample replaced before it was taken (depth 1)
    assert received == [] and node.undecodable == 1
    assert getattr(node, "fatal_error", None) is None
    node.destroy_node()
