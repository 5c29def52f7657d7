"""Message classes and CDR conversion without the ROS runtime: rosbags classes for the 1 kHz path.

loco_core.messages builds messages through a type resolver; `wire_types` is the ROS-free one,
loco_ros.node_helpers.rclpy_types the rclpy one.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

from loco_bag.cdr_codegen import codec
from loco_bag.typestore import store_for


def wire_types(name: str) -> Any:
    """The rosbags class of a full type name, for what a node publishes as CDR."""
    return store_for(name).types[name]


@functools.cache
def _codec(type_name: str) -> tuple[Callable[[Any], bytes], Callable[[bytes], Any]] | None:
    """The generated (encode, decode) of a type (loco_bag.cdr_codegen), or None: rosbags then."""
    return codec(store_for(type_name), type_name)


def to_cdr(msg: Any) -> bytes:
    """A message built with wire_types as the CDR bytes rclpy publishes as is (publish of serialized data).

    Serialising here and publishing the bytes costs less than rclpy's conversion of the nested
    Python message to C and its serialisation; subscribers see the same CDR. The encoder is
    generated from the type's definition (loco_bag.cdr_codegen), byte for byte what rosbags
    writes; a type it does not handle goes through rosbags.
    """
    generated = _codec(msg.__msgtype__)
    if generated is not None:
        return generated[0](msg)
    return bytes(store_for(msg.__msgtype__).serialize_cdr(msg, msg.__msgtype__))


def from_cdr(data: bytes, type_name: str) -> Any:
    """The wire_types message decoded from CDR bytes (raises on a malformed payload).

    Little-endian CDR of a type the generator handles is decoded by its generated decoder;
    anything else (big-endian CDR, other types) by rosbags.
    """
    generated = _codec(type_name)
    if generated is not None and data[1:2] == b"\x01" and data[:1] == b"\x00":
        return generated[1](data)
    return store_for(type_name).deserialize_cdr(data, type_name)
