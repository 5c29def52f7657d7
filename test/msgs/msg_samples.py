"""Message types under test, a filler that gives every field a distinct value, and
field-by-field comparison of rclpy messages (with each other or with rosbags objects)."""

from __future__ import annotations

import itertools
import re
from typing import Any

import numpy as np
from geometry_msgs.msg import TwistWithCovarianceStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState

from loco_msgs.msg import AdhesionEstimate, NotchCommand, SimGroundTruth, SimStatus, TorqueCommand

#: (topic as in docs/interfaces.md, rclpy class)
LOCO_TOPICS: tuple[tuple[str, type], ...] = (
    ("notch", NotchCommand),
    ("estimate", AdhesionEstimate),
    ("torque_command", TorqueCommand),
    ("sim/ground_truth", SimGroundTruth),
    ("sim/status", SimStatus),
)
STANDARD_TOPICS: tuple[tuple[str, type], ...] = (
    ("motor_feedback", JointState),
    ("radar/ground_speed", TwistWithCovarianceStamped),
    ("imu", Imu),
    ("clock", Clock),
)
ALL_TOPICS = LOCO_TOPICS + STANDARD_TOPICS

_INT_RANGES = {
    "octet": (0, 255),
    "uint8": (0, 255),
    "int8": (-128, 127),
    "char": (0, 255),
    "uint16": (0, 2**16 - 1),
    "int16": (-(2**15), 2**15 - 1),
    "uint32": (0, 2**32 - 1),
    "int32": (-(2**31), 2**31 - 1),
    "uint64": (0, 2**64 - 1),
    "int64": (-(2**63), 2**63 - 1),
}
_FLOATS = {"float", "double"}
_SEQUENCE_LENGTH = 4
_ARRAY_RE = re.compile(r"^(?P<base>[\w/]+)\[(?P<size>\d+)\]$")
_SEQUENCE_RE = re.compile(r"^sequence<(?P<base>[\w/]+)(?:, \d+)?>$")


def type_name(cls: type) -> str:
    """``pkg/msg/Name`` for an rclpy message class."""
    package = cls.__module__.split(".")[0]
    return f"{package}/msg/{cls.__name__}"


def _scalar(base: str, counter: itertools.count) -> Any:
    n = next(counter)
    if base in _FLOATS:
        return n + 0.125 if base == "float" else n * 1.5e3 + 1.0 / 3.0
    if base in _INT_RANGES:
        low, high = _INT_RANGES[base]
        if base == "uint32":  # keep builtin_interfaces/Time.nanosec a valid value
            return (n * 7919) % 1_000_000_000
        return low + (n * 37 + 1) % (high - low + 1) if high < 2**16 else n * 1_000_003
    if base == "boolean":
        return n % 2 == 0
    if base in {"string", "wstring"}:
        return f"value_{n}"
    raise TypeError(f"no filler for field type {base}")


def fill(msg: Any, counter: itertools.count | None = None) -> Any:
    """Give every field of ``msg`` (recursively) a distinct non-default value, in place."""
    counter = itertools.count(1) if counter is None else counter
    for name, field_type in msg.get_fields_and_field_types().items():
        array = _ARRAY_RE.match(field_type)
        sequence = _SEQUENCE_RE.match(field_type)
        if array or sequence:
            match = array or sequence
            base = match.group("base")
            size = int(array.group("size")) if array else _SEQUENCE_LENGTH
            if "/" in base:
                raise TypeError(f"arrays of messages are not filled ({name}: {field_type})")
            setattr(msg, name, [_scalar(base, counter) for _ in range(size)])
        elif "/" in field_type:
            fill(getattr(msg, name), counter)
        else:
            setattr(msg, name, _scalar(field_type, counter))
    return msg


def make_sample(cls: type) -> Any:
    return fill(cls())


def assert_same_fields(expected: Any, actual: Any, path: str = "") -> None:
    """Compare every field of the rclpy message ``expected`` with ``actual`` (rclpy message
    or rosbags object), recursively; floats must be bit-identical (CDR is lossless)."""
    for name, field_type in expected.get_fields_and_field_types().items():
        where = f"{path}.{name}" if path else name
        assert hasattr(actual, name), f"{where}: missing in {type(actual).__name__}"
        want, got = getattr(expected, name), getattr(actual, name)
        if _ARRAY_RE.match(field_type) or _SEQUENCE_RE.match(field_type):
            want_list, got_list = list(want), list(got)
            assert len(want_list) == len(got_list), f"{where}: length {len(got_list)} != {len(want_list)}"
            if want_list and isinstance(want_list[0], str):
                assert got_list == want_list, f"{where}: {got_list} != {want_list}"
            else:
                np.testing.assert_array_equal(np.asarray(got_list), np.asarray(want_list), err_msg=where)
        elif "/" in field_type:
            assert_same_fields(want, got, where)
        else:
            assert got == want, f"{where}: {got!r} != {want!r}"
