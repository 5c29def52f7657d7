"""loco_ros.intra: in-process delivery between the nodes of one process, with the topics' QoS."""

from __future__ import annotations

import time

import numpy as np
import pytest

from loco_core import messages as m
from loco_core.signals import Measurements
from loco_ros import intra, node_helpers as rc
from loco_bag.cdr import to_cdr, wire_types

JOINT_STATE = "sensor_msgs/msg/JointState"


def _frame(k: int) -> bytes:
    sample = Measurements(stamp_ns=1_000_000 * k, motor_velocity=np.full(4, float(k)), motor_torque=np.zeros(4))
    return to_cdr(m.motor_feedback_msg(wire_types, sample))


@pytest.fixture
def bus_nodes(rclpy_context):
    """A bus on the context and two nodes on it (a publisher's and a subscriber's)."""
    import rclpy

    bus = intra.install(rclpy_context)
    nodes = [rclpy.create_node(name, context=rclpy_context) for name in ("intra_pub", "intra_sub")]
    yield bus, nodes
    for node in nodes:
        node.destroy_node()


def _stamps(received) -> list[int]:
    return [m.stamp_of(msg) for msg in received]


def _settle(bus) -> None:
    """Run the bus until its queues are empty: one run() returns after POLL_EXECUTOR_NS of work to let the
    executor poll (a first delivery in a fresh process, with its first-use costs, can take that long)."""
    bus.run()
    while bus.foreground or bus.background or bus.outbound:
        bus.run()


def test_a_local_sample_reaches_the_subscriber_with_its_qos_depth(bus_nodes):
    bus, (pub_node, sub_node) = bus_nodes
    pub = rc.publisher(pub_node, JOINT_STATE, "motor_feedback")
    latest, stream = [], []
    rc.stream_subscription(sub_node, JOINT_STATE, "motor_feedback", latest.append)  # keep last 1
    rc.subscription(sub_node, JOINT_STATE, "motor_feedback", stream.append)  # stream: 1000
    for k in range(3):
        pub.publish(_frame(k))
    assert latest == [] and stream == []  # delivered by the loop, not inside publish
    _settle(bus)
    assert _stamps(latest) == [2_000_000]  # the newest only, as a LATEST reader takes it
    assert _stamps(stream) == [0, 1_000_000, 2_000_000]  # all of them, in order


def test_no_dds_reader_for_a_topic_published_in_the_process(bus_nodes):
    bus, (pub_node, sub_node) = bus_nodes
    early = rc.stream_subscription(sub_node, JOINT_STATE, "motor_feedback", lambda msg: None)
    assert early.dds is not None  # nothing local yet: outside publishers are heard
    pub = rc.publisher(pub_node, JOINT_STATE, "motor_feedback")
    late = rc.stream_subscription(sub_node, JOINT_STATE, "motor_feedback", lambda msg: None)
    assert early.dds is None and late.dds is None  # no DDS copy of the local samples
    assert pub.get_subscription_count() == 2 and late.get_publisher_count() == 1
    pub.publish(_frame(0))
    assert not bus.outbound  # no outside subscriber: no DDS write


def test_an_outside_subscriber_gets_the_sample_over_dds(bus_nodes, ros_domain_id):
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor

    bus, (pub_node, _) = bus_nodes
    pub = rc.publisher(pub_node, JOINT_STATE, "motor_feedback")
    outside = Context()
    rclpy.init(context=outside, domain_id=ros_domain_id)
    try:
        node = rclpy.create_node("outside", context=outside)
        received = []
        rc.subscription(node, JOINT_STATE, "motor_feedback", received.append, raw=True)
        executor = EventsExecutor(context=outside)
        executor.add_node(node)
        deadline = time.monotonic() + 10.0
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        pub._counted_at = -intra.SUBSCRIBER_COUNT_TTL_NS  # recount now, not after the TTL
        local = []
        rc.stream_subscription(bus_nodes[1][1], JOINT_STATE, "motor_feedback", local.append)
        pub.publish(_frame(7))
        assert len(bus.outbound) == 1 and not received  # the DDS write waits for the local work
        _settle(bus)
        assert _stamps(local) == [7_000_000] and not bus.outbound
        while not received and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert received == [_frame(7)]
        executor.shutdown()
        node.destroy_node()
    finally:
        outside.try_shutdown()


def test_a_latched_sample_reaches_a_later_local_subscription(bus_nodes):
    bus, (pub_node, sub_node) = bus_nodes
    pub = rc.publisher(pub_node, "std_msgs/msg/String", "scenario")
    from std_msgs.msg import String

    pub.publish(String(data="first"))
    pub.publish(String(data="current"))
    received = []
    rc.subscription(sub_node, "std_msgs/msg/String", "scenario", received.append)
    _settle(bus)
    assert [msg.data for msg in received] == ["current"]  # transient local, keep last 1


def test_background_subscriptions_wait_for_the_foreground(bus_nodes):
    bus, (pub_node, sub_node) = bus_nodes
    pub = rc.publisher(pub_node, JOINT_STATE, "motor_feedback")
    order = []
    rc.subscription(
        sub_node, JOINT_STATE, "motor_feedback", lambda data: order.append("recorder"), raw=True, background=True
    )
    rc.stream_subscription(sub_node, JOINT_STATE, "motor_feedback", lambda msg: order.append("estimator"))
    pub.publish(_frame(0))
    pub.publish(_frame(1))
    _settle(bus)
    assert order == ["estimator", "recorder", "recorder"]


def test_call_at_runs_at_its_time_on_the_loop(bus_nodes):
    bus, (node, _) = bus_nodes
    called = []
    due = time.perf_counter_ns() + 300_000
    rc.call_at(node, due, lambda: called.append(time.perf_counter_ns()))
    assert called == []
    while not called:
        bus.run()
    assert called[0] >= due


def test_finish_queued_writes_the_background_samples_and_drops_the_foreground(bus_nodes):
    bus, (pub_node, sub_node) = bus_nodes
    pub = rc.publisher(pub_node, JOINT_STATE, "motor_feedback")
    recorded, estimated = [], []
    rc.subscription(sub_node, JOINT_STATE, "motor_feedback", recorded.append, raw=True, background=True)
    rc.stream_subscription(sub_node, JOINT_STATE, "motor_feedback", estimated.append)
    for k in range(3):
        pub.publish(_frame(k))
    bus.finish_queued()
    assert recorded == [_frame(k) for k in range(3)] and estimated == []


def test_local_subscriptions_of_a_sample_share_one_decoded_message(bus_nodes):
    bus, (pub_node, sub_node) = bus_nodes
    pub = rc.publisher(pub_node, JOINT_STATE, "motor_feedback")
    first, second = [], []
    rc.stream_subscription(sub_node, JOINT_STATE, "motor_feedback", first.append)
    rc.stream_subscription(pub_node, JOINT_STATE, "motor_feedback", second.append)
    for k in range(2):
        pub.publish(_frame(k))
        _settle(bus)
    assert [a is b for a, b in zip(first, second)] == [True, True]  # decoded once per sample
    assert _stamps(first) == _stamps(second) == [0, 1_000_000]
    assert not first[1].velocity.flags.writeable  # nobody can change it under the other


def test_a_due_call_at_goes_before_the_background_samples(bus_nodes):
    bus, (pub_node, sub_node) = bus_nodes
    pub = rc.publisher(pub_node, JOINT_STATE, "motor_feedback")
    order = []
    rc.subscription(
        sub_node, JOINT_STATE, "motor_feedback", lambda data: order.append("recorded"), raw=True, background=True
    )  # as the composed recorder's
    for k in range(3):
        pub.publish(_frame(k))
    bus.call_at(time.perf_counter_ns(), lambda: order.append("tick"))  # due now: the PCC tick
    _settle(bus)
    assert order == ["tick", "recorded", "recorded", "recorded"]


def _queue_frames(bus_nodes, received, count: int):
    bus, (pub_node, sub_node) = bus_nodes
    pub = rc.publisher(pub_node, JOINT_STATE, "motor_feedback")
    rc.subscription(sub_node, JOINT_STATE, "motor_feedback", received.append)
    for k in range(count):
        pub.publish(_frame(k))


def test_lock_step_polls_the_executor_once_its_time_has_come(bus_nodes, monkeypatch):
    monkeypatch.setattr(intra, "POLL_EXECUTOR_NS", 0)  # the poll is due from the start
    received: list = []
    _queue_frames(bus_nodes, received, 3)
    assert bus_nodes[0].run() == 0.0
    assert len(received) == 1  # no call at a time pending: the executor's turn after one sample


def test_real_time_polls_the_executor_in_the_slack_not_between_a_sample_and_the_tick(bus_nodes, monkeypatch):
    monkeypatch.setattr(intra, "POLL_EXECUTOR_NS", 0)
    bus = bus_nodes[0]
    received: list = []
    _queue_frames(bus_nodes, received, 3)
    ticks: list = []
    bus.call_at(time.perf_counter_ns() + intra.POLL_SLACK_NS // 2, lambda: ticks.append(1))  # the tick is close
    assert bus.run() == 0.0
    assert len(received) == 3 and ticks == [1]  # every sample and the tick before the executor's turn


def test_real_time_takes_the_executor_turn_when_the_tick_is_far_enough(bus_nodes, monkeypatch):
    monkeypatch.setattr(intra, "POLL_EXECUTOR_NS", 0)
    bus = bus_nodes[0]
    ticks: list = []
    bus.call_at(time.perf_counter_ns() + (intra.POLL_SLACK_NS + intra.SPIN_AHEAD_NS) // 2, lambda: ticks.append(1))
    assert bus.run() == 0.0
    assert ticks == []  # polled in the slack; the tick is still to come


def test_real_time_defers_a_poll_no_longer_than_its_bound(bus_nodes, monkeypatch):
    monkeypatch.setattr(intra, "POLL_EXECUTOR_NS", 0)
    monkeypatch.setattr(intra, "POLL_DEFER_NS", 0)
    bus = bus_nodes[0]
    received: list = []
    _queue_frames(bus_nodes, received, 3)
    bus.call_at(time.perf_counter_ns() + intra.POLL_SLACK_NS // 2, lambda: None)
    assert bus.run() == 0.0
    assert len(received) == 1  # overdue at once: the executor's turn after one sample, as in lock-step


# ------------------------------------------------ departures from ROS 2 semantics (docs/interfaces.md)
def test_the_bus_is_an_attribute_of_the_rclpy_context(bus_nodes, rclpy_context):
    bus, (node, _) = bus_nodes
    assert rclpy_context.loco_bus is bus and intra.bus_of(node) is bus and rc.has_bus(node)


def test_local_delivery_ignores_reliability_where_dds_would_not_match(bus_nodes):
    """A reliable reader does not match a best-effort writer in DDS; in-process the samples arrive."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    bus, (pub_node, sub_node) = bus_nodes
    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    pub = rc.local_publisher(
        pub_node, pub_node.create_publisher(rc.rclpy_types(JOINT_STATE), "motor_feedback", best_effort)
    )
    received = []
    rc.stream_subscription(sub_node, JOINT_STATE, "motor_feedback", received.append)  # reliable, the topic's
    pub.publish(_frame(3))
    _settle(bus)
    assert _stamps(received) == [3_000_000]


def test_other_processes_are_heard_again_once_the_last_local_publisher_goes(bus_nodes):
    bus, (pub_node, sub_node) = bus_nodes
    first = rc.publisher(pub_node, JOINT_STATE, "motor_feedback")
    second = rc.publisher(pub_node, JOINT_STATE, "motor_feedback")
    sub = rc.stream_subscription(sub_node, JOINT_STATE, "motor_feedback", lambda msg: None)
    assert sub.dds is None
    pub_node.destroy_publisher(intra.release(first))
    assert sub.dds is None  # one local publisher is left
    pub_node.destroy_publisher(intra.release(second))
    assert sub.dds is not None and sub.get_publisher_count() == 0
