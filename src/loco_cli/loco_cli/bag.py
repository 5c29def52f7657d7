"""rosbag2 (MCAP) files of a run: the topics of docs/interfaces.md, written and read with rosbags.

Offline runs and graph runs write the same topics and types, so one analysis
path (`loco report`) serves both. The scenario that produced a run travels in
the bag itself, as its YAML text on the latched `scenario` topic.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError

from loco_cli.bagtypes import typestore
from loco_core.errors import LocoError

TOPIC_TYPES: dict[str, str] = {
    "scenario": "std_msgs/msg/String",
    "notch": "loco_msgs/msg/NotchCommand",
    "motor_feedback": "sensor_msgs/msg/JointState",
    "radar/ground_speed": "geometry_msgs/msg/TwistWithCovarianceStamped",
    "imu": "sensor_msgs/msg/Imu",
    "estimate": "loco_msgs/msg/AdhesionEstimate",
    "estimate/full": "loco_msgs/msg/AdhesionEstimate",
    "torque_command": "loco_msgs/msg/TorqueCommand",
    "sim/ground_truth": "loco_msgs/msg/SimGroundTruth",
    "sim/status": "loco_msgs/msg/SimStatus",
}
"""Every topic a run records, with its type (relative names, as in docs/interfaces.md)."""


class BagError(LocoError):
    """A bag is missing, unreadable, or lacks what an analysis needs."""


class BagWriter:
    """Writes messages (typestore objects) to an MCAP rosbag2; use as a context manager."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path}: already exists (choose a new --out directory)")
        self.store = typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._connections: dict[str, Any] = {}
        self.count = 0

    def types(self, name: str):
        """The typestore class of a full type name (the `types` resolver of loco_core.messages)."""
        return self.store.types[name]

    def __enter__(self) -> "BagWriter":
        self._writer.open()
        return self

    def __exit__(self, *exc) -> None:
        self._writer.close()

    def write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        connection = self._connections.get(topic)
        if connection is None:
            connection = self._writer.add_connection(topic, TOPIC_TYPES[topic], typestore=self.store)
            self._connections[topic] = connection
        self._writer.write(connection, int(stamp_ns), self.store.serialize_cdr(msg, TOPIC_TYPES[topic]))
        self.count += 1

    def write_raw(self, topic: str, stamp_ns: int, data: bytes) -> None:
        """Already-serialised CDR bytes (the recorder subscribes raw)."""
        connection = self._connections.get(topic)
        if connection is None:
            connection = self._writer.add_connection(topic, TOPIC_TYPES[topic], typestore=self.store)
            self._connections[topic] = connection
        self._writer.write(connection, int(stamp_ns), data)
        self.count += 1


@dataclass
class BagContents:
    """All messages of a bag, deserialised, per topic in log-time order."""

    path: Path
    messages: dict[str, list[Any]] = field(default_factory=dict)

    def topic(self, name: str, *, required: bool = True) -> list[Any]:
        if name not in self.messages or not self.messages[name]:
            if required:
                raise BagError(f"{self.path}: no messages on topic '{name}'")
            return []
        return self.messages[name]

    @cached_property
    def scenario_text(self) -> str:
        msgs = self.topic("scenario")
        return msgs[0].data


def read_bag(path: Path | str, topics: tuple[str, ...] | None = None) -> BagContents:
    """Read the named topics (default: all known) of a bag directory."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    store = typestore()
    messages: dict[str, list[Any]] = defaultdict(list)
    try:
        with Reader(path) as reader:
            wanted = [c for c in reader.connections if c.topic in TOPIC_TYPES and (topics is None or c.topic in topics)]
            for connection, _, raw in reader.messages(connections=wanted):
                messages[connection.topic].append(store.deserialize_cdr(raw, connection.msgtype))
    except ReaderError as error:
        raise BagError(f"{path}: not a readable rosbag2: {error}") from None
    return BagContents(path=path, messages=dict(messages))


def write_recording(recording, path: Path | str, scenario_text: str) -> int:
    """Write an offline Recording (loco_cli.closed_loop) as a bag; returns the message count."""
    from loco_core import messages as m

    scenario, g = recording.scenario, recording.params.environment.g
    noise = scenario.noise
    with BagWriter(path) as bag:
        t = bag.types
        first = recording.measurements[0].stamp_ns if recording.measurements else 0
        bag.write("scenario", first, t("std_msgs/msg/String")(data=scenario_text))
        for stamp, notch in recording.notches:
            bag.write("notch", stamp, m.notch_msg(t, stamp, notch))
        for k, meas in enumerate(recording.measurements):
            stamp = meas.stamp_ns
            bag.write("motor_feedback", stamp, m.motor_feedback_msg(t, meas))
            if meas.radar_stamp_ns == stamp:
                bag.write("radar/ground_speed", stamp, m.radar_msg(t, meas.radar_speed, stamp, noise.radar_speed_mps**2))
            bag.write("imu", stamp, m.imu_msg(t, meas, g, noise.pitch_rad**2, noise.pitch_rate_radps**2,
                                              noise.acceleration_mps2**2))
            for name, estimates in recording.estimates.items():
                topic = "estimate" if name == next(iter(recording.estimates)) else f"estimate/{name}"
                bag.write(topic, stamp, m.estimate_msg(t, estimates[k], name))
            bag.write("torque_command", stamp, m.torque_command_msg(t, recording.commands[k]))
            bag.write("sim/ground_truth", stamp, m.ground_truth_msg(t, recording.truths[k]))
        return bag.count
