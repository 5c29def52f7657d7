"""rosbag2 (MCAP) files as rosbag2 writes them, and reading them back; ROS-free (rosbags).

Offline runs and graph runs write the same topics and types (`loco_core.topics`), so one
analysis path (`loco report`) serves both. Topics are recorded with absolute names
(`/torque_command`) and their offered QoS profiles in metadata.yaml (so latched topics replay
latched), and `ros_distro: jazzy`, as `ros2 bag record` does. Reading accepts absolute and
relative names (older bags). The scenario that produced a run travels in the bag itself, as
its YAML text on the latched `scenario` topic.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Sequence

import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError

from loco_core.errors import LocoError
from loco_core.topics import BY_NAME, QOS_ROLES, TOPIC_TYPES, QosSpec, relative_name
from loco_ros.typestore import typestore

ROS_DISTRO = "jazzy"
_UNSET = QosTime(sec=0, nsec=0)    # deadline, lifespan, lease: the rmw default (infinite)


class BagError(LocoError):
    """A bag is missing, unreadable, or lacks what an analysis needs."""


def bag_qos(spec: QosSpec) -> Qos:
    """A topic role's profile in rosbags' form (what metadata.yaml lists as offered)."""
    return Qos(history=QosHistory.KEEP_LAST, depth=spec.depth,
               reliability=QosReliability.RELIABLE if spec.reliable else QosReliability.BEST_EFFORT,
               durability=QosDurability.TRANSIENT_LOCAL if spec.transient_local else QosDurability.VOLATILE,
               deadline=_UNSET, lifespan=_UNSET, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=_UNSET, avoid_ros_namespace_conventions=False)


def absolute_name(topic: str, namespace: str = "/") -> str:
    return topic if topic.startswith("/") else namespace.rstrip("/") + "/" + topic


class BagWriter:
    """Writes messages (typestore objects or CDR bytes) to an MCAP rosbag2; use as a context manager.

    `topic` is always the table name (`torque_command`); it is recorded as `bag_name` (the
    node's resolved name) or `namespace` + name, with `offered_qos` or the table role's profile.
    """

    def __init__(self, path: Path | str, *, namespace: str = "/", chunk_bytes: int | None = None):
        """`chunk_bytes`: close each MCAP chunk once it holds this much (default: rosbags' 1 MiB).

        Closing a chunk writes its message index in Python, about 5 µs a message: 5 ms for a
        1 MiB chunk, a stall of five PCC periods for a recorder in the PCC loop's process;
        16 KiB chunks cost about 0.1 ms each (docs/benchmarks.md).
        """
        self.path = Path(path)
        self.chunk_bytes = chunk_bytes
        if self.path.exists():
            raise BagError(f"{self.path}: already exists (choose a new --out directory)")
        self.namespace = namespace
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
        _set_ros_distro(self.path / "metadata.yaml")

    def add_topic(self, topic: str, *, bag_name: str | None = None, offered_qos: Sequence[Qos] | None = None):
        """Declare a topic before its first message (write/write_raw declare it with the defaults)."""
        if topic in self._connections:
            return self._connections[topic]
        if offered_qos is None:
            offered_qos = [bag_qos(QOS_ROLES[BY_NAME[topic].qos])]
        connection = self._writer.add_connection(bag_name or absolute_name(topic, self.namespace),
                                                 TOPIC_TYPES[topic], typestore=self.store,
                                                 offered_qos_profiles=list(offered_qos))
        self._connections[topic] = connection
        return connection

    def write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        self.write_raw(topic, stamp_ns, self.store.serialize_cdr(msg, TOPIC_TYPES[topic]))

    def write_raw(self, topic: str, stamp_ns: int, data: bytes) -> None:
        """Already-serialised CDR bytes (the recorder subscribes raw)."""
        connection = self._connections.get(topic) or self.add_topic(topic)
        self._writer.write(connection, int(stamp_ns), data)
        self.count += 1
        if self.chunk_bytes is not None:
            storage = self._writer.storage        # rosbags 0.11's MCAP writer (requirements.lock pins it)
            if storage.chunk.bio.tell() >= self.chunk_bytes:
                storage.close_chunk()


def _set_ros_distro(metadata: Path) -> None:
    """rosbags writes `ros_distro: rosbags`; rosbag2 writes the distribution that recorded the bag."""
    if not metadata.is_file():
        return
    data = yaml.safe_load(metadata.read_text())
    data["rosbag2_bagfile_information"]["ros_distro"] = ROS_DISTRO
    metadata.write_text(yaml.safe_dump(data, sort_keys=False))


@dataclass
class BagContents:
    """All messages of a bag, deserialised, per topic (table name) in log-time order."""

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


def read_raw(path: Path | str, topics: Sequence[str] | None = None):
    """(table topic name, log time ns, CDR bytes) of the named topics (default: all known), in log order."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    try:
        with Reader(path) as reader:
            wanted = {c.id: relative_name(c.topic) for c in reader.connections}
            wanted = {i: name for i, name in wanted.items()
                      if name in TOPIC_TYPES and (topics is None or name in topics)}
            connections = [c for c in reader.connections if c.id in wanted]
            for connection, log_ns, raw in reader.messages(connections=connections):
                yield wanted[connection.id], int(log_ns), bytes(raw)
    except (ReaderError, OSError) as error:
        raise BagError(f"{path}: not a readable rosbag2: {error}") from None


def read_bag(path: Path | str, topics: tuple[str, ...] | None = None) -> BagContents:
    """Read the named topics (default: all known) of a bag directory."""
    store = typestore()
    messages: dict[str, list[Any]] = defaultdict(list)
    for topic, _, raw in read_raw(path, topics):
        messages[topic].append(store.deserialize_cdr(raw, TOPIC_TYPES[topic]))
    return BagContents(path=Path(path), messages=dict(messages))
