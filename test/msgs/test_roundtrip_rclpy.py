"""Every message type of the interface is published and received between two rclpy nodes
on the test run's own ROS domain, and arrives with every field intact."""

from __future__ import annotations

import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msg_samples import ALL_TOPICS, assert_same_fields, make_sample

# The interface's stream profile (docs/interfaces.md): reliable so that no sample is lost
# between matched endpoints; one message is sent after matching, so depth 1 suffices here.
TEST_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
MATCH_TIMEOUT_S = 10.0
RECEIVE_TIMEOUT_S = 5.0


def _spin_until(executor: SingleThreadedExecutor, done, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not done():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.02)
    return True


@pytest.mark.parametrize(("topic", "msg_type"), ALL_TOPICS, ids=[t for t, _ in ALL_TOPICS])
def test_publish_subscribe_roundtrip(rclpy_context, topic: str, msg_type: type) -> None:
    sent = make_sample(msg_type)
    received: list = []

    talker = rclpy.create_node("roundtrip_talker", context=rclpy_context)
    listener = rclpy.create_node("roundtrip_listener", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    try:
        publisher = talker.create_publisher(msg_type, topic, TEST_QOS)
        subscription = listener.create_subscription(msg_type, topic, received.append, TEST_QOS)
        executor.add_node(talker)
        executor.add_node(listener)

        matched = _spin_until(
            executor,
            lambda: publisher.get_subscription_count() >= 1 and listener.count_publishers(topic) >= 1,
            MATCH_TIMEOUT_S,
        )
        assert matched, f"{topic}: publisher and subscription did not match in {MATCH_TIMEOUT_S} s"

        publisher.publish(sent)
        assert _spin_until(executor, lambda: received, RECEIVE_TIMEOUT_S), f"{topic}: nothing received"

        assert len(received) == 1
        assert type(received[0]) is msg_type
        assert_same_fields(sent, received[0])
        assert received[0] == sent
        listener.destroy_subscription(subscription)
    finally:
        executor.shutdown()
        talker.destroy_node()
        listener.destroy_node()
