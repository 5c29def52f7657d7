"""The graph's topics, written once: relative name, message type and QoS role (docs/interfaces.md).

ROS-free, so the offline bag writer, the analysis, the recorder and the nodes share it;
`loco_ros.qos` maps each role to its rclpy QoS profile.

Roles (the reasons are beside the profiles in `loco_ros.qos`):
- stream: per-sample topics as published and recorded (reliable, keep last 1000, volatile);
- latest: the nodes' own per-sample inputs (reliable, keep last 1, volatile);
- latched: state, not a stream (reliable, keep last 1, transient local);
- clock: /clock (reliable, keep last 1, volatile).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

QosRole = Literal["stream", "latest", "latched", "clock"]


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data (history is always KEEP_LAST)."""

    depth: int
    reliable: bool
    transient_local: bool


QOS_ROLES: dict[str, QosSpec] = {
    "stream": QosSpec(depth=1000, reliable=True, transient_local=False),
    "latest": QosSpec(depth=1, reliable=True, transient_local=False),
    "latched": QosSpec(depth=1, reliable=True, transient_local=True),
    "clock": QosSpec(depth=1, reliable=True, transient_local=False),
}


@dataclass(frozen=True)
class Topic:
    name: str  # relative to the node's namespace (absolute only for /clock)
    type: str  # full type name, e.g. "sensor_msgs/msg/JointState"
    qos: QosRole
    recorded: bool = True  # what the recorder and the offline bags write


TOPICS: tuple[Topic, ...] = (
    Topic("scenario", "std_msgs/msg/String", "latched"),
    Topic("notch", "loco_msgs/msg/NotchCommand", "latched"),
    Topic("motor_feedback", "sensor_msgs/msg/JointState", "stream"),
    Topic("radar/ground_speed", "geometry_msgs/msg/TwistWithCovarianceStamped", "stream"),
    Topic("imu", "sensor_msgs/msg/Imu", "stream"),
    Topic("estimate", "loco_msgs/msg/AdhesionEstimate", "stream"),
    Topic("estimate/full", "loco_msgs/msg/AdhesionEstimate", "stream"),
    Topic("torque_command", "loco_msgs/msg/TorqueCommand", "stream"),
    Topic("sim/ground_truth", "loco_msgs/msg/SimGroundTruth", "stream"),
    Topic("sim/status", "loco_msgs/msg/SimStatus", "stream"),
    Topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", "stream"),  # the PCC bridge's link health
    Topic("/clock", "rosgraph_msgs/msg/Clock", "clock", recorded=False),
)
BY_NAME: dict[str, Topic] = {topic.name: topic for topic in TOPICS}

TOPIC_TYPES: dict[str, str] = {t.name: t.type for t in TOPICS if t.recorded}
"""Every topic a run records, with its type (relative names)."""

HEADERLESS = frozenset(t.name for t in TOPICS if t.type == "std_msgs/msg/String")
"""Recorded topics without a std_msgs/Header (logged at time 0)."""


def relative_name(name: str) -> str:
    """A recorded topic's table name from a bag's name: `/torque_command` and `torque_command` alike.

    Bags record absolute names as rosbag2 does (`/torque_command`, or `/loco1/torque_command`
    in a namespace); older bags of this project have relative names. A namespace prefix is
    dropped when the rest is a known topic.
    """
    if name in TOPIC_TYPES:  # an absolute table name (/diagnostics)
        return name
    bare = name.lstrip("/")
    if bare in TOPIC_TYPES:
        return bare
    for topic in TOPIC_TYPES:
        if bare.endswith("/" + topic):
            return topic
    return bare
