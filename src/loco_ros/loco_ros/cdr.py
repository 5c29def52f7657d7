"""Message classes and CDR conversion: rclpy classes for rclpy, rosbags classes for the 1 kHz path.

loco_core.messages builds messages through a type resolver; `rclpy_types` and
`wire_types` are the two resolvers a node uses.
"""

from __future__ import annotations

import functools
import importlib
from typing import Any

from loco_ros.typestore import shared_typestore


@functools.cache
def rclpy_types(name: str) -> Any:
    """The rclpy class of a full type name ("sensor_msgs/msg/JointState")."""
    package, kind, cls = name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), cls)


def wire_types(name: str) -> Any:
    """The rosbags class of a full type name, for what a node publishes as CDR."""
    return shared_typestore().types[name]


def to_cdr(msg: Any) -> bytes:
    """A message built with wire_types as the CDR bytes rclpy publishes as is (publish of serialized data).

    Serialising with rosbags and publishing the bytes costs less than rclpy's conversion of
    the nested Python message to C and its serialisation; subscribers see the same CDR.
    """
    return bytes(shared_typestore().serialize_cdr(msg, msg.__msgtype__))


def from_cdr(data: bytes, type_name: str) -> Any:
    """The wire_types message decoded from CDR bytes (rosbags; raises on a malformed payload)."""
    return shared_typestore().deserialize_cdr(data, type_name)
