"""rosbag2 (MCAP) files as rosbag2 writes them, and reading them back; ROS-free (rosbags).

Offline runs and graph runs write the same topics and types (`loco_core.topics`), so one
analysis path (`loco report`) serves both. Topics are recorded with absolute names
(`/torque_command`) and their offered QoS profiles in metadata.yaml (so latched topics replay
latched), and `ros_distro: jazzy`, as `ros2 bag record` does. Reading accepts absolute and
relative names (older bags). The scenario that produced a run travels in the bag itself, as
its YAML text on the latched `scenario` topic.

A writer that dies (kill -9, a crash) leaves an MCAP without its summary and footer and no
metadata.yaml; rosbags refuses such a bag. With `flush_interval_s` the writer closes the open
chunk and hands the file to the operating system at least that often, so the file on disk
then lacks at most the last interval's messages; `reindex` rebuilds a complete bag from it
(what `ros2 bag reindex` does for rosbag2), reading the MCAP records in file order and keeping
every complete chunk (`loco bag reindex`, and `loco report` on its own).
"""

from __future__ import annotations

import shutil
import struct
import time
import zlib
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np
import numpy.typing as npt
import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from loco_core.errors import LocoError
from loco_core.topics import BY_NAME, QOS_ROLES, TOPIC_TYPES, QosSpec, relative_name
from loco_bag.mcap import (
    DEFAULT_CHUNK_BYTES,
    MESSAGE_HEAD,
    MESSAGE_HEAD_DTYPE,
    ChunkSpan,
    McapWriter,
    chunk_message_offsets,
    chunk_records,
    read_summary,
    read_summary_chunks,
)
from loco_bag.typestore import shared_typestore, store_for

if TYPE_CHECKING:
    from loco_bag.cdr_columns import RecordLayout

ROS_DISTRO = "jazzy"
_UNSET = QosTime(sec=0, nsec=0)  # deadline, lifespan, lease: the rmw default (infinite)


class BagError(LocoError):
    """A bag is missing, unreadable, or lacks what an analysis needs."""


def bag_qos(spec: QosSpec) -> Qos:
    """A topic role's profile in rosbags' form (what metadata.yaml lists as offered)."""
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=spec.depth,
        reliability=QosReliability.RELIABLE if spec.reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if spec.transient_local else QosDurability.VOLATILE,
        deadline=_UNSET,
        lifespan=_UNSET,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_UNSET,
        avoid_ros_namespace_conventions=False,
    )


def absolute_name(topic: str, namespace: str = "/") -> str:
    return topic if topic.startswith("/") else namespace.rstrip("/") + "/" + topic


class BagWriter:
    """Writes messages (typestore objects or CDR bytes) to an MCAP rosbag2; use as a context manager.

    `topic` is always the table name (`torque_command`); it is recorded as `bag_name` (the
    node's resolved name) or `namespace` + name, with `offered_qos` or the table role's profile.
    The MCAP file (loco_bag.mcap) and metadata.yaml are as rosbags' Writer writes them
    (rosbag2 version 9, uncompressed chunks), with `ros_distro: jazzy`.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        namespace: str = "/",
        chunk_bytes: int | None = None,
        flush_interval_s: float | None = None,
    ):
        """`chunk_bytes`: close each MCAP chunk once it holds this much (default 1 MiB, as rosbags).

        A chunk's close writes its message index (numpy, a few µs plus about 20 ns a message); small
        chunks (a recorder's 16 KiB) keep the close, and what a crash can lose, small.

        `flush_interval_s`: also flush() at the first write at least this long after the last
        flush, so a writer killed mid-run leaves at most that much of a steady stream unwritten
        (`reindex` recovers the rest; a caller whose messages may pause calls flush() on a
        timer, as loco_ros.recorder does). Default: flush only when a chunk fills.
        """
        self.path = Path(path)
        self.chunk_bytes = DEFAULT_CHUNK_BYTES if chunk_bytes is None else chunk_bytes
        self.flush_interval_ns = None if flush_interval_s is None else int(flush_interval_s * 1e9)
        self._flush_due_ns = 0
        if self.path.exists():
            raise BagError(f"{self.path}: already exists (choose a new --out directory)")
        self.namespace = namespace
        self._mcap: McapWriter | None = None
        self._by_table: dict[str, int] = {}
        self._channels: list[_Channel] = []
        self._schemas: dict[str, int] = {}
        self.count = 0

    def types(self, name: str) -> Any:
        """The typestore class of a full type name (the `types` resolver of loco_core.messages)."""
        return store_for(name).types[name]

    def __enter__(self) -> "BagWriter":
        try:
            self.path.mkdir(mode=0o755, parents=True)
            self._mcap = McapWriter(self.path / f"{self.path.name}.mcap", library=LIBRARY, chunk_bytes=self.chunk_bytes)
            self._mcap.flush()  # the MCAP header: a bag killed before its first chunk is one
        except FileExistsError:
            raise BagError(f"{self.path}: already exists (choose a new --out directory)") from None
        except OSError as error:
            raise BagError(f"{self.path}: cannot write: {error.strerror}") from None
        self._schedule_flush()
        return self

    def __exit__(self, *exc: object) -> None:
        mcap = self._open()
        mcap.close_chunk()
        information = self._metadata(mcap)
        mcap.close({"serialized_metadata": yaml.safe_dump(information).strip()})
        self._mcap = None
        metadata = self.path / "metadata.yaml"
        temporary = metadata.with_suffix(".yaml.tmp")
        temporary.write_text(yaml.safe_dump({"rosbag2_bagfile_information": information}), "utf8")
        temporary.replace(metadata)

    def _open(self) -> McapWriter:
        if self._mcap is None:
            raise BagError(f"{self.path}: the bag is not open (use BagWriter as a context manager)")
        return self._mcap

    # ------------------------------------------------------------------ topics
    def add_topic(self, topic: str, *, bag_name: str | None = None, offered_qos: Sequence[Qos] | None = None) -> int:
        """Declare a topic before its first message (write/write_raw declare it with the defaults); its channel id."""
        if topic in self._by_table:
            return self._by_table[topic]
        if topic not in TOPIC_TYPES:
            raise BagError(f"{self.path}: unknown topic '{topic}' (loco_core.topics lists the bag's topics)")
        if offered_qos is None:
            offered_qos = [bag_qos(QOS_ROLES[BY_NAME[topic].qos])]
        channel_id = self.add_channel(bag_name or absolute_name(topic, self.namespace), TOPIC_TYPES[topic], offered_qos)
        self._by_table[topic] = channel_id
        return channel_id

    def channel_id(self, topic: str) -> int:
        """The channel of a table topic (declared with the defaults if new), for write_records."""
        return self._by_table.get(topic) or self.add_topic(topic)

    def add_channel(
        self, name: str, msgtype: str, offered_qos: Sequence[Qos], serialization_format: str = "cdr"
    ) -> int:
        """Declare a bag topic by its recorded name and type (reindex); its channel id."""
        mcap = self._open()
        store = store_for(msgtype)  # the process's cached store; the full one only for a type outside the project's
        if msgtype not in store.types:
            raise BagError(f"{self.path}: topic {name} has type {msgtype}, which this project does not know")
        if msgtype not in self._schemas:
            definition, _ = store.generate_msgdef(msgtype, ros_version=2)
            encoding = "ros2idl" if definition.startswith("=" * 80 + "\nIDL: ") else "ros2msg"
            self._schemas[msgtype] = len(self._schemas) + 1
            mcap.add_schema(self._schemas[msgtype], msgtype, encoding, definition)
        channel = _Channel(
            len(self._channels) + 1, name, msgtype, serialization_format, tuple(offered_qos), store.hash_rihs01(msgtype)
        )
        self._channels.append(channel)
        mcap.add_channel(
            channel.id,
            self._schemas[msgtype],
            name,
            serialization_format,
            {"offered_qos_profiles": yaml.safe_dump(_qos_dicts(channel.offered_qos)).strip()},
        )
        return channel.id

    # ------------------------------------------------------------------ messages
    def serialize(self, topic: str, msg: Any) -> bytes:
        """A message of a table topic as its CDR bytes."""
        return bytes(store_for(TOPIC_TYPES[topic]).serialize_cdr(msg, TOPIC_TYPES[topic]))

    def write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        self.write_raw(topic, stamp_ns, self.serialize(topic, msg))

    def write_raw(self, topic: str, stamp_ns: int, data: bytes | memoryview) -> None:
        """Already-serialised CDR bytes (the recorder subscribes raw)."""
        self.write_channel(self._by_table.get(topic) or self.add_topic(topic), int(stamp_ns), data)

    def write_channel(self, channel_id: int, log_ns: int, data: bytes | memoryview) -> None:
        """One message on a channel of add_channel / add_topic / channel_id."""
        self._open().write(channel_id, log_ns, data)
        self.count += 1
        self._maybe_flush()

    def write_records(
        self,
        channel_ids: npt.ArrayLike,
        log_ns: npt.ArrayLike,
        payload: Any,
        offsets: npt.ArrayLike,
        sizes: npt.ArrayLike,
    ) -> None:
        """Many messages at once, in order: message i on channel `channel_ids[i]` (channel_id()) at `log_ns[i]`,
        its CDR bytes `payload[offsets[i]:offsets[i] + sizes[i]]` (a bytes-like buffer)."""
        ids = np.asarray(channel_ids, dtype=np.int64)
        if ids.size and not set(np.unique(ids).tolist()) <= {c.id for c in self._channels}:
            raise BagError(f"{self.path}: write_records names a channel the bag does not declare")
        self._open().write_many(ids, log_ns, payload, offsets, sizes)
        self.count += int(ids.size)
        self._maybe_flush()

    def _maybe_flush(self) -> None:
        if self.flush_interval_ns is not None and time.monotonic_ns() >= self._flush_due_ns:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk (if it holds a message) and hand the file to the OS (no fsync).

        After it, a killed process loses none of the messages written so far (an OS crash may).
        It costs the chunk close and one write(2) of the chunk and its message index.
        """
        self._open().flush()
        self._schedule_flush()

    @property
    def chunks(self) -> int:
        """The chunks written so far (the open one not counted)."""
        return self._open().chunks

    def _schedule_flush(self) -> None:
        if self.flush_interval_ns is not None:
            self._flush_due_ns = time.monotonic_ns() + self.flush_interval_ns

    def _metadata(self, mcap: McapWriter) -> dict[str, Any]:
        """The rosbag2_bagfile_information of metadata.yaml, as rosbags' Writer (version 9) fills it."""
        start = _NO_TIME if mcap.start_ns is None else mcap.start_ns
        duration = 0 if mcap.end_ns is None else mcap.end_ns - start
        count = sum(mcap.channel_counts.values())
        name = mcap.path.name
        return {
            "version": 9,
            "storage_identifier": "mcap",
            "relative_file_paths": [name],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": c.name,
                        "type": c.msgtype,
                        "serialization_format": c.serialization_format,
                        "offered_qos_profiles": _qos_dicts(c.offered_qos),
                        "type_description_hash": c.type_hash,
                    },
                    "message_count": mcap.channel_counts[c.id],
                }
                for c in self._channels
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [
                {
                    "path": name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": None,
            "ros_distro": ROS_DISTRO,
        }


LIBRARY = "loco_bag"
"""The MCAP header's library field."""
_NO_TIME = 2**63 - 1  # rosbags' starting time of a bag without messages


@dataclass(frozen=True)
class _Channel:
    id: int
    name: str
    msgtype: str
    serialization_format: str
    offered_qos: tuple[Qos, ...]
    type_hash: str


def _qos_dicts(profiles: Sequence[Qos]) -> list[dict[str, Any]]:
    """QoS profiles as rosbag2 (version 9) lists them in metadata.yaml and the MCAP channel metadata."""

    def duration(value: QosTime) -> dict[str, int]:
        return {"sec": value.sec, "nsec": value.nsec}

    return [
        {
            "history": q.history.name.lower(),
            "depth": q.depth,
            "reliability": q.reliability.name.lower(),
            "durability": q.durability.name.lower(),
            "deadline": duration(q.deadline),
            "lifespan": duration(q.lifespan),
            "liveliness": q.liveliness.name.lower(),
            "liveliness_lease_duration": duration(q.liveliness_lease_duration),
            "avoid_ros_namespace_conventions": q.avoid_ros_namespace_conventions,
        }
        for q in profiles
    ]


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
        return str(msgs[0].data)


def _rosbags_reader() -> Any:
    """rosbags' Reader, imported when a bag needs it: a finished MCAP of ours is read without it, and its import
    and YAML parsing would cost `loco offline` and `loco report` 0.1-0.2 s."""
    from rosbags.rosbag2 import Reader

    return Reader


def _reader_errors() -> tuple[type[Exception], ...]:
    """What a failing rosbags Reader raises (evaluated only when an exception is being matched)."""
    from rosbags.rosbag2.errors import ReaderError

    return (ReaderError, OSError)


@contextmanager
def rosbags_errors(path: Path) -> Iterator[None]:
    """What a failing rosbags Reader raises inside the block, as one BagError line naming `path`."""
    try:
        yield
    except _reader_errors() as error:
        raise BagError(f"{path}: not a readable rosbag2: {error}") from None


def _parse_qos(text: str) -> Any:
    from rosbags.rosbag2.metadata import parse_qos

    return parse_qos(text)


def check_bag_path(path: Path) -> None:
    """BagError unless `path` exists and, if a directory, holds a bag's files (metadata.yaml or an MCAP)."""
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    if path.is_dir() and not (path / "metadata.yaml").is_file() and not any(path.glob("*.mcap")):
        raise BagError(f"{path}: not a bag directory (no metadata.yaml and no .mcap file)")


def read_raw(path: Path | str, topics: Sequence[str] | None = None) -> Iterator[tuple[str, int, bytes]]:
    """(table topic name, log time ns, CDR bytes) of the named topics (default: all known), in log order."""
    path = Path(path)
    check_bag_path(path)
    with rosbags_errors(path), _rosbags_reader()(path) as reader:
        wanted = {c.id: relative_name(c.topic) for c in reader.connections}
        wanted = {i: name for i, name in wanted.items() if name in TOPIC_TYPES and (topics is None or name in topics)}
        connections = [c for c in reader.connections if c.id in wanted]
        for connection, log_ns, raw in reader.messages(connections=connections):
            yield wanted[connection.id], int(log_ns), bytes(raw)


def read_bag(path: Path | str, topics: tuple[str, ...] | None = None) -> BagContents:
    """Read the named topics (default: all known) of a bag directory."""
    messages: dict[str, list[Any]] = defaultdict(list)
    for topic, _, raw in read_raw(path, topics):
        messages[topic].append(store_for(TOPIC_TYPES[topic]).deserialize_cdr(raw, TOPIC_TYPES[topic]))
    return BagContents(path=Path(path), messages=dict(messages))


# ---------------------------------------------------------------- column-wise reading
@dataclass
class TopicColumns:
    """One topic of a bag: log times and the wanted fields as arrays (one row per message, log-time order),
    or, for a topic read whole (`fields` None), its messages deserialised."""

    topic: str
    log_ns: np.ndarray
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    messages: list[Any] | None = None

    def __len__(self) -> int:
        return int(self.log_ns.size)

    @property
    def stamp_ns(self) -> np.ndarray:
        """Header stamps (int64 ns); read_columns always reads them for a topic with a header."""
        stamps: np.ndarray = (
            self.columns["header.stamp.sec"].astype(np.int64) * 1_000_000_000 + self.columns["header.stamp.nanosec"]
        )
        return stamps

    def rows(self, index: slice | np.ndarray) -> "TopicColumns":
        """The rows `index` selects (a slice, a mask or indices), as a TopicColumns of their own."""
        messages = None
        if self.messages is not None:
            messages = [self.messages[i] for i in np.arange(len(self))[index]]
        return TopicColumns(
            self.topic, self.log_ns[index], {name: v[index] for name, v in self.columns.items()}, messages
        )

    @classmethod
    def concatenate(cls, parts: Sequence["TopicColumns"]) -> "TopicColumns":
        """The rows of `parts` one after the other (at least one part)."""
        if len(parts) == 1:
            return parts[0]
        first = parts[0]
        messages = None if first.messages is None else [msg for part in parts for msg in part.messages or ()]
        return cls(
            first.topic,
            np.concatenate([p.log_ns for p in parts]),
            {name: np.concatenate([p.columns[name] for p in parts]) for name in first.columns},
            messages,
        )


STAMP_FIELDS = ("header.stamp.sec", "header.stamp.nanosec")


class _TopicDecoder:
    """Decodes one topic's messages, a batch at a time, into its wanted columns (or messages)."""

    def __init__(self, topic: str, type_name: str, fields: Sequence[str] | None, path: Path):
        self.topic, self.type_name, self.path = topic, type_name, path
        self.fields = None if fields is None else tuple(dict.fromkeys(tuple(STAMP_FIELDS) + tuple(fields)))
        self.layout: RecordLayout | None = None
        self.decoded = 0

    def decode(self, messages: "_Messages") -> TopicColumns:
        """The batch's messages as columns, in log-time order (file order among equal times)."""
        order = np.argsort(messages.log_ns, kind="stable")
        if np.any(order[1:] < order[:-1]):
            messages = messages.take(order)
        first, self.decoded = self.decoded, self.decoded + len(messages)
        if self.fields is None:
            store = shared_typestore()
            return TopicColumns(
                self.topic,
                messages.log_ns,
                messages=[
                    store.deserialize_cdr(bytes(messages.payload(i)), self.type_name) for i in range(len(messages))
                ],
            )
        return TopicColumns(self.topic, messages.log_ns, self._columns(messages, first, self.fields))

    def _columns(self, messages: "_Messages", first: int, fields: tuple[str, ...]) -> dict[str, np.ndarray]:
        from loco_bag.cdr import from_cdr
        from loco_bag.cdr_columns import RecordLayout

        layout = self.layout
        if layout is None:
            layout = self.layout = RecordLayout.of(from_cdr(bytes(messages.payload(0)), self.type_name))
            missing = [name for name in fields if name not in (layout.dtype.names or ())]
            if missing:
                raise BagError(f"{self.path}: topic {self.topic} ({self.type_name}) has no field {missing[0]}")
        rows = messages.rows(layout.size)
        records = None if rows is None else layout.decode(rows)
        if records is not None and bool(np.all(layout.matches(records))):
            return {name: records[name].copy() for name in fields}
        columns = {}
        for name in fields:
            sub = layout.dtype[name]
            columns[name] = np.empty((len(messages),) + sub.shape, dtype=sub.base)
        for row in range(len(messages)):  # another layout: message by message
            self._one(columns, row, messages.payload(row), first + row)
        return columns

    def _one(self, columns: dict[str, np.ndarray], row: int, raw: memoryview, number: int) -> None:
        from loco_bag.cdr import from_cdr

        try:
            msg = from_cdr(bytes(raw), self.type_name)
        except Exception as error:  # a malformed payload: rosbags and the generated decoder raise various
            raise BagError(f"{self.path}: topic {self.topic}: message {number} does not decode: {error}") from None
        for name in columns:
            value = msg
            for part in name.split("."):
                value = getattr(value, part)
            columns[name][row] = value


class _TopicReader:
    """Gathers one topic's decoded batches into columns preallocated from the bag's message count."""

    def __init__(self, topic: str, count: int, path: Path):
        self.topic, self.count, self.path, self.rows = topic, count, path, 0
        self.log_ns = np.empty(count, dtype=np.int64)
        self.columns: dict[str, np.ndarray] = {}
        self.messages: list[Any] | None = None

    def add(self, batch: TopicColumns) -> None:
        n = len(batch)
        if self.rows + n > self.count:
            raise BagError(f"{self.path}: topic {self.topic} has more messages than its index counts")
        rows = slice(self.rows, self.rows + n)
        self.log_ns[rows] = batch.log_ns
        self.rows += n
        if batch.messages is not None:
            self.messages = self.messages if self.messages is not None else []
            self.messages.extend(batch.messages)
        for name, values in batch.columns.items():
            if name not in self.columns:
                self.columns[name] = np.empty((self.count,) + values.shape[1:], dtype=values.dtype)
            self.columns[name][rows] = values

    def result(self) -> TopicColumns:
        order: np.ndarray | None = np.argsort(self.log_ns[: self.rows], kind="stable")
        if np.all(order == np.arange(self.rows)):
            order = None
        log_ns = self.log_ns[: self.rows] if order is None else self.log_ns[order]
        if self.messages is not None:
            messages = self.messages if order is None else [self.messages[i] for i in order]
            return TopicColumns(self.topic, log_ns, messages=messages)
        columns = {
            name: (values[: self.rows] if order is None else values[order]) for name, values in self.columns.items()
        }
        return TopicColumns(self.topic, log_ns, columns)


@dataclass
class _Messages:
    """Some messages of one channel: log times, and where each one's CDR bytes are in a buffer."""

    log_ns: np.ndarray
    data: np.ndarray
    """uint8: the buffer (a chunk's records, or the payloads back to back)."""
    starts: np.ndarray
    sizes: np.ndarray

    def __len__(self) -> int:
        return int(self.log_ns.size)

    @classmethod
    def of(cls, log_ns: Sequence[int] | np.ndarray, payloads: Sequence[bytes | memoryview]) -> "_Messages":
        sizes = np.array([len(p) for p in payloads], dtype=np.int64)
        return cls(
            np.asarray(log_ns, dtype=np.int64),
            np.frombuffer(b"".join(payloads), dtype=np.uint8),
            np.cumsum(sizes) - sizes,
            sizes,
        )

    def payload(self, i: int) -> memoryview:
        start = int(self.starts[i])
        return memoryview(self.data.data)[start : start + int(self.sizes[i])]

    def take(self, index: np.ndarray) -> "_Messages":
        return _Messages(self.log_ns[index], self.data, self.starts[index], self.sizes[index])

    def rows(self, width: int) -> np.ndarray | None:
        """The payloads as an (n, width) uint8 array if every one is `width` bytes long, else None."""
        if not bool(np.all(self.sizes == width)):
            return None
        n = len(self)
        steps = np.diff(self.starts)
        if n == 1 or (bool(np.all(steps == steps[0])) and steps[0] >= 0):  # a steady schedule: a strided view
            step = int(steps[0]) if n > 1 else width
            view = np.ndarray(
                (n, width), dtype=np.uint8, buffer=self.data, offset=int(self.starts[0]), strides=(step, 1)
            )
            return np.ascontiguousarray(view)
        gathered: np.ndarray = self.data[self.starts[:, None] + np.arange(width)]
        return gathered

    def compact(self) -> "_Messages":
        """The same messages with their payloads back to back in a buffer of their own."""
        width = int(self.sizes[0])
        rows = self.rows(width)
        if rows is None:
            return _Messages.of(self.log_ns, [self.payload(i) for i in range(len(self))])
        return _Messages(self.log_ns, rows.reshape(-1), np.arange(len(self), dtype=np.int64) * width, self.sizes)

    @classmethod
    def concatenate(cls, parts: Sequence["_Messages"]) -> "_Messages":
        if len(parts) == 1:
            return parts[0]
        compact = [p.compact() for p in parts]
        offsets = np.cumsum([p.data.size for p in compact]) - [p.data.size for p in compact]
        return cls(
            np.concatenate([p.log_ns for p in compact]),
            np.concatenate([p.data for p in compact]),
            np.concatenate([p.starts + at for p, at in zip(compact, offsets)]),
            np.concatenate([p.sizes for p in compact]),
        )


_Batch = dict[int, _Messages]
"""Messages of some channels: channel id -> its messages."""


class ColumnReader:
    """The wanted topics (table names) of a bag, a batch of messages at a time, column by column.

    `wanted` maps a topic to the fields to read (dotted paths as loco_bag.cdr_columns names them,
    e.g. "velocity", "twist.twist.linear.x"; the header stamp is always read), or to None for a
    topic read whole as messages (the scenario String). `counts` holds each wanted topic the bag
    has, with its message count from the bag's index. `batches()` reads the MCAP file one chunk
    at a time (another storage: a message at a time) and yields, per batch of at least
    BATCH_MESSAGES, the messages of each wanted topic in it, in log-time order within the batch;
    the batches are in file order. Memory: a batch's messages, whatever the bag's length.
    """

    BATCH_MESSAGES = 2048
    """Messages decoded together at least: a recorder's MCAP chunks (16 KiB) hold a few dozen each."""

    def __init__(self, path: Path | str, wanted: Mapping[str, Sequence[str] | None]):
        self.path = Path(path)
        check_bag_path(self.path)
        self.counts: dict[str, int] = defaultdict(int)
        self._channels: dict[int, str] = {}
        self._channel_counts: dict[int, int] = {}
        types: dict[str, str] = {}
        channels = self._topics()
        self.topics = sorted({topic for _, topic, _, _ in channels})
        """Every topic of the bag as it names it (wanted or not)."""
        for channel_id, topic, msgtype, count in channels:
            name = relative_name(topic)
            if name in wanted and name in TOPIC_TYPES:
                self._channels[channel_id], types[name] = name, msgtype
                self._channel_counts[channel_id] = count
                self.counts[name] += count
        self.counts = dict(self.counts)
        self._decoders = {name: _TopicDecoder(name, types[name], wanted[name], self.path) for name in self.counts}

    def _topics(self) -> list[tuple[int, str, str, int]]:
        """(channel id, topic, type, message count) of each channel: from the MCAP summary when the bag is
        one finished MCAP (no YAML to parse), else as rosbags' Reader lists them."""
        mcap = sorted(self.path.glob("*.mcap")) if self.path.is_dir() else []
        if len(mcap) == 1 and (self.path / "metadata.yaml").is_file():
            with rosbags_errors(self.path), mcap[0].open("rb") as f:
                summary = read_summary(f, mcap[0].stat().st_size)
            counts = None if summary is None else summary.message_counts
            if summary is not None and counts is not None and not any(span.compression for span in summary.chunks):
                return [(i, topic, msgtype, counts.get(i, 0)) for i, (topic, msgtype) in summary.channels.items()]
        with rosbags_errors(self.path), _rosbags_reader()(self.path) as reader:
            return [(c.id, c.topic, c.msgtype, c.msgcount) for c in reader.connections]

    def batches(self) -> Iterator[dict[str, TopicColumns]]:
        mcap = sorted(self.path.glob("*.mcap"))
        with rosbags_errors(self.path):
            raw = (
                _mcap_batches(mcap[0], self._channels, self._channel_counts)
                if len(mcap) == 1 and not _compressed(mcap[0])
                else self._rosbags_batches()
            )
            for batch in _merged(raw, self.BATCH_MESSAGES):
                yield {
                    self._channels[c]: self._decoders[self._channels[c]].decode(messages)
                    for c, messages in batch.items()
                }

    def _rosbags_batches(self) -> Iterator[_Batch]:
        """Another storage (sqlite3): through rosbags."""
        with _rosbags_reader()(self.path) as reader:
            connections = [c for c in reader.connections if c.id in self._channels]
            for connection, log_ns, raw in reader.messages(connections=connections):
                yield {connection.id: _Messages.of([log_ns], [raw])}


def _merged(batches: Iterable[_Batch], messages: int) -> Iterator[_Batch]:
    """The batches joined (in order) into batches of at least `messages` messages (the last may hold fewer)."""
    joined: dict[int, list[_Messages]] = {}
    count = 0
    for batch in batches:
        for channel, part in batch.items():
            joined.setdefault(channel, []).append(part)
            count += len(part)
        if count >= messages:
            yield {channel: _Messages.concatenate(parts) for channel, parts in joined.items()}
            joined, count = {}, 0
    if joined:
        yield {channel: _Messages.concatenate(parts) for channel, parts in joined.items()}


def read_columns(path: Path | str, wanted: Mapping[str, Sequence[str] | None]) -> dict[str, TopicColumns]:
    """The wanted topics (table names) of a bag, whole, column by column, without a Python object per message.

    `wanted` as for ColumnReader. A topic the bag lacks is absent from the result. Only the wanted
    columns are kept, so a long bag costs the memory of its arrays. Rows are in log-time order
    (file order among equal times).
    """
    reader = ColumnReader(path, wanted)
    topics = {name: _TopicReader(name, count, reader.path) for name, count in reader.counts.items()}
    for batch in reader.batches():
        for name, columns in batch.items():
            topics[name].add(columns)
    return {name: topic.result() for name, topic in topics.items()}


_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _mcap_batches(mcap: Path, channels: dict[int, str], counts: Mapping[int, int]) -> Iterator[_Batch]:
    """The message records of the wanted channels, per MCAP chunk (or lone message record): channel ->
    its messages. Through the chunks' message indexes when the summary indexes every message
    (`counts` per channel), else a scan of every record."""
    with mcap.open("rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise BagError(f"{mcap}: not an MCAP file (no MCAP magic at its start)")
        spans = read_summary_chunks(f, mcap.stat().st_size)
        if spans is not None and _indexes_all(spans, counts):
            yield from _indexed_batches(f, mcap, sorted(spans, key=lambda span: span.start), set(channels))
        else:
            f.seek(len(MCAP_MAGIC))
            yield from _scanned_batches(f, mcap, channels)


def _compressed(mcap: Path) -> bool:
    """A finished MCAP with compressed chunks (rosbag2 may write zstd or lz4): read through rosbags."""
    with mcap.open("rb") as f:
        spans = read_summary_chunks(f, mcap.stat().st_size)
    return spans is not None and any(span.compression for span in spans)


def _indexes_all(spans: Sequence[ChunkSpan], counts: Mapping[int, int]) -> bool:
    """The chunks' message indexes count every message of the wanted channels."""
    indexed: dict[int, int] = defaultdict(int)
    for span in spans:
        for channel, count in span.message_counts().items():
            indexed[channel] += count
    return all(indexed.get(channel, 0) == count for channel, count in counts.items())


def _indexed_batches(f: BinaryIO, mcap: Path, spans: Sequence[ChunkSpan], channels: set[int]) -> Iterator[_Batch]:
    for span in spans:
        if not channels & span.index_offsets.keys():
            continue
        try:
            records = np.frombuffer(chunk_records(f, span), dtype=np.uint8)
            batch = {
                channel: _indexed_messages(records, channel, log_ns, offsets)
                for channel, (log_ns, offsets) in chunk_message_offsets(f, span, channels).items()
            }
        except (ValueError, struct.error):
            raise BagError(
                f"{mcap}: a chunk at byte {span.start} does not match its index (loco bag reindex rebuilds the bag)"
            ) from None
        if batch:
            yield batch


def _indexed_messages(records: np.ndarray, channel: int, log_ns: np.ndarray, offsets: np.ndarray) -> _Messages:
    """A channel's messages of a chunk at their indexed offsets, in file order; ValueError if a record is not there."""
    order = np.argsort(offsets, kind="stable")
    offsets, log_ns = offsets[order], log_ns[order]
    if offsets.size and (offsets[0] < 0 or offsets[-1] + MESSAGE_HEAD.size > records.size):
        raise ValueError("an index entry outside its chunk")
    steps = np.diff(offsets)
    if steps.size and bool(np.all(steps == steps[0])):  # a steady schedule: the heads as a strided view
        heads = np.ndarray(
            (offsets.size,), dtype=MESSAGE_HEAD_DTYPE, buffer=records, offset=int(offsets[0]), strides=(int(steps[0]),)
        )
    else:
        heads = records[offsets[:, None] + np.arange(MESSAGE_HEAD.size)].view(MESSAGE_HEAD_DTYPE).ravel()
    sizes = heads["length"].astype(np.int64) - 22
    starts = offsets + MESSAGE_HEAD.size
    if (
        np.any(heads["op"] != _MESSAGE)
        or np.any(heads["channel"] != channel)
        or np.any(sizes < 0)
        or np.any(heads["log_time"].astype(np.int64) != log_ns)
        or np.any(starts + sizes > records.size)
    ):
        raise ValueError("an index entry that is not its message")
    return _Messages(log_ns, records, starts, sizes)


def _scanned_batches(f: BinaryIO, mcap: Path, channels: dict[int, str]) -> Iterator[_Batch]:
    """Every record in file order (a bag without a usable index)."""
    while True:
        head = f.read(_RECORD_HEAD.size)
        if len(head) < _RECORD_HEAD.size:
            return
        op, length = _RECORD_HEAD.unpack(head)
        if op in (_DATA_END, _FOOTER):
            return
        content = f.read(length)
        if len(content) < length:
            raise BagError(f"{mcap}: cut short inside a record (loco bag reindex rebuilds it)")
        batch = None
        if op == _CHUNK:
            try:
                batch = _chunk_messages(memoryview(_chunk_content(content)), channels)
            except _Torn:
                raise BagError(f"{mcap}: a chunk does not read (loco bag reindex rebuilds the bag)") from None
        elif op == _MESSAGE:
            batch = _chunk_messages(memoryview(head + content), channels)
        if batch:
            yield batch


def _chunk_content(content: bytes) -> bytes:
    """The records of a Chunk record's content; _Torn if they do not check out."""
    fields = _Fields(content)
    fields.take(16)  # message start and end time
    size, crc = fields.uint("<Q"), fields.uint("<I")
    compression = fields.string()
    records = fields.take(fields.uint("<Q"))
    if compression:
        raise BagError(f"chunk compression {compression!r}: loco_bag reads uncompressed MCAP only")
    if len(records) != size or (crc and zlib.crc32(records) != crc):
        raise _Torn
    return records


def _chunk_messages(records: memoryview, channels: dict[int, str]) -> _Batch:
    found: dict[int, tuple[list[int], list[memoryview]]] = {}
    at, end = 0, len(records)
    unpack_head, unpack_message = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    while at < end:
        op, length = unpack_head(records, at)
        start = at + 9
        at = start + length
        if op == _MESSAGE:
            channel, _, log_ns, _ = unpack_message(records, start)
            if channel in channels:
                logs, data = found.setdefault(channel, ([], []))
                logs.append(log_ns)
                data.append(records[start + 22 : at])
    return {channel: _Messages.of(logs, data) for channel, (logs, data) in found.items()}


# ---------------------------------------------------------------- a bag whose writer died
MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _DATA_END = 0x02, 0x03, 0x04, 0x05, 0x06, 0x0F
_RECORD_HEAD = struct.Struct("<BQ")  # MCAP record: opcode, content length, then the content
ORIGINAL_SUFFIX = ".orig"
REINDEX_WORK = ".reindex"


class _Torn(Exception):
    """A record that runs past the end of what holds it, or whose fields do not parse."""


class _Fields:
    """The little-endian fields of one MCAP record's content, read in order."""

    def __init__(self, data: bytes):
        self.data, self.at = data, 0

    def take(self, n: int) -> bytes:
        if n < 0 or self.at + n > len(self.data):
            raise _Torn
        self.at += n
        return self.data[self.at - n : self.at]

    def uint(self, fmt: str) -> int:
        value: int = struct.unpack(fmt, self.take(struct.calcsize(fmt)))[0]
        return value

    def string(self) -> str:
        try:
            return self.take(self.uint("<I")).decode()
        except UnicodeDecodeError:
            raise _Torn from None

    def string_map(self) -> dict[str, str]:
        inner = _Fields(self.take(self.uint("<I")))
        pairs = {}
        while inner.at < len(inner.data):
            key = inner.string()
            pairs[key] = inner.string()
        return pairs

    def rest(self) -> bytes:
        return self.take(len(self.data) - self.at)


def _records(data: bytes) -> Iterator[tuple[int, bytes]]:
    """(opcode, content) of the records that fill `data` (a chunk's records); _Torn if one is cut."""
    at = 0
    while at < len(data):
        if at + _RECORD_HEAD.size > len(data):
            raise _Torn
        op, length = _RECORD_HEAD.unpack_from(data, at)
        at += _RECORD_HEAD.size
        if at + length > len(data):
            raise _Torn
        yield op, data[at : at + length]
        at += length


@dataclass(frozen=True)
class RecoveredTopic:
    """One MCAP channel as rosbag2 writes it: topic, type, serialisation and offered QoS."""

    channel_id: int
    topic: str
    msgtype: str
    serialization_format: str
    offered_qos: tuple[Qos, ...]


@dataclass
class McapScan:
    """What a sequential read of an MCAP found: the file's readable part and its contents."""

    path: Path
    size: int
    readable_bytes: int = 0
    """Where the last whole record read ends (the data section's end in a finished file)."""
    chunks: int = 0
    messages: int = 0
    complete: bool = False
    """The data section ended as written (DataEnd or Footer record): the writer closed the file."""

    @property
    def torn_bytes(self) -> int:
        """The bytes after the last whole record of an unfinished file (a finished one's summary is not torn)."""
        return 0 if self.complete else self.size - self.readable_bytes


OnTopic = Callable[[RecoveredTopic], None]
OnMessage = Callable[[int, int, bytes], None]


class _Scanner:
    """Reads MCAP records in file order, passing on every topic and message of each whole record."""

    def __init__(self, scan: McapScan, on_topic: OnTopic, on_message: OnMessage):
        self.scan, self.on_topic, self.on_message = scan, on_topic, on_message
        self.schemas: dict[int, str] = {}
        self.channels: set[int] = set()

    def run(self, f: BinaryIO) -> None:
        magic = f.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC:
            if MCAP_MAGIC.startswith(magic):  # empty or cut short: the writer died at once
                return
            raise BagError(f"{self.scan.path}: not an MCAP file (no MCAP magic at its start)")
        self.scan.readable_bytes = len(MCAP_MAGIC)
        while not self.scan.complete:
            head = f.read(_RECORD_HEAD.size)
            if len(head) < _RECORD_HEAD.size:
                return
            op, length = _RECORD_HEAD.unpack(head)
            if length > self.scan.size - f.tell():
                return
            try:
                self.record(op, f.read(length))
            except _Torn:
                return
            self.scan.readable_bytes = f.tell()

    def record(self, op: int, content: bytes) -> None:
        if op == _CHUNK:
            self.chunk(content)
        elif op in (_DATA_END, _FOOTER):
            self.scan.complete = True
        else:
            self.apply([(op, content)])

    def chunk(self, content: bytes) -> None:
        self.apply(list(_records(_chunk_content(content))))  # a chunk counts whole or not at all
        self.scan.chunks += 1

    def apply(self, records: list[tuple[int, bytes]]) -> None:
        parsed = [self.parse(op, content) for op, content in records]
        for item in parsed:
            if isinstance(item, RecoveredTopic):
                self.channels.add(item.channel_id)
                self.on_topic(item)
            elif item is not None and item[0] in self.channels:
                self.scan.messages += 1
                self.on_message(*item)

    def parse(self, op: int, content: bytes) -> RecoveredTopic | tuple[int, int, bytes] | None:
        fields = _Fields(content)
        if op == _SCHEMA:
            schema_id, name = fields.uint("<H"), fields.string()
            self.schemas[schema_id] = name
            return None
        if op == _CHANNEL:
            channel_id, schema_id = fields.uint("<H"), fields.uint("<H")
            topic, encoding, metadata = fields.string(), fields.string(), fields.string_map()
            if schema_id not in self.schemas:
                raise _Torn
            return RecoveredTopic(
                channel_id,
                topic,
                self.schemas[schema_id],
                encoding,
                tuple(_parse_qos(metadata.get("offered_qos_profiles", ""))),
            )
        if op == _MESSAGE:
            channel_id = fields.uint("<H")
            fields.take(4)  # sequence
            log_time = fields.uint("<Q")
            fields.take(8)  # publish time
            return channel_id, log_time, fields.rest()
        return None  # indexes, statistics, attachments: rebuilt or not needed


def _no_topic(topic: RecoveredTopic) -> None:
    pass


def _no_message(channel_id: int, log_ns: int, data: bytes) -> None:
    pass


def scan_mcap(path: Path | str, on_topic: OnTopic = _no_topic, on_message: OnMessage = _no_message) -> McapScan:
    """Read an MCAP file record by record up to its end or its first torn record.

    Calls `on_topic(RecoveredTopic)` for each channel and `on_message(channel id, log time ns,
    CDR bytes)` for each message, in file order, of every whole record (a chunk only if all of
    it is there). Needs no summary, index or footer: a writer killed mid-run leaves none.
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            scan = McapScan(path=path, size=path.stat().st_size)
            _Scanner(scan, on_topic, on_message).run(f)
    except OSError as error:
        raise BagError(f"{path}: cannot read: {error.strerror}") from None
    return scan


@dataclass(frozen=True)
class Reindexed:
    """A bag rebuilt by `reindex`: its new MCAP and metadata.yaml, and the original kept beside them."""

    bag: Path
    original: Path
    scan: McapScan
    topics: dict[str, int]
    """Messages per (bag) topic name, channels without messages included."""

    def line(self) -> str:
        torn = f", {self.scan.torn_bytes} bytes of a torn tail dropped" if self.scan.torn_bytes else ""
        return (
            f"{self.bag}: reindexed: {self.scan.messages} messages on {len(self.topics)} topics from "
            f"{self.scan.chunks} chunks{torn}; the original is {self.original.name}"
        )


def mcap_file(path: Path) -> Path:
    """The one MCAP file of a bag directory."""
    found = sorted(path.glob("*.mcap"))
    if len(found) != 1:
        raise BagError(f"{path}: expected one .mcap file in the bag directory, found {len(found)}")
    return found[0]


def needs_reindex(path: Path | str) -> bool:
    """A bag directory with an MCAP file that rosbags cannot open (no metadata.yaml, no footer)."""
    path = Path(path)
    if not path.is_dir() or not any(path.glob("*.mcap")):
        return False
    try:
        with _rosbags_reader()(path):
            return False
    except Exception as error:
        if isinstance(error, (*_reader_errors(), KeyError, ValueError)):
            return True
        raise


def reindex(path: Path | str) -> Reindexed:
    """Rebuild a bag whose writer died: a complete MCAP and metadata.yaml, as rosbags writes them.

    The messages of every whole record of the old MCAP (scan_mcap) go, in file order, into a new
    bag with the same topic names, types, serialisation and offered QoS; the old file is kept as
    `<name>.mcap.orig` (an old metadata.yaml as `metadata.yaml.orig`).
    """
    path = Path(path)
    if not path.is_dir():
        raise BagError(f"{path}: no such bag directory")
    source = mcap_file(path)
    original = source.with_name(source.name + ORIGINAL_SUFFIX)
    if original.exists():
        raise BagError(f"{original}: already exists (the original of an earlier reindex); move it away first")
    work = path / REINDEX_WORK  # a leftover of an interrupted reindex goes
    try:
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir()
        scan, topics = _rewrite(source, work / path.name)
        metadata = path / "metadata.yaml"
        if metadata.exists():
            metadata.rename(metadata.with_name(metadata.name + ORIGINAL_SUFFIX))
        source.rename(original)
        (work / path.name / f"{path.name}.mcap").rename(path / f"{path.name}.mcap")
        (work / path.name / "metadata.yaml").rename(metadata)
    except OSError as error:
        raise BagError(f"{path}: cannot rebuild: {error}") from None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return Reindexed(bag=path, original=original, scan=scan, topics=topics)


def _rewrite(source: Path, target: Path) -> tuple[McapScan, dict[str, int]]:
    """Copy the recoverable messages of `source` into a new bag directory `target`."""
    channels: dict[int, int] = {}
    names: dict[int, str] = {}
    topics: dict[str, int] = {}

    def on_topic(topic: RecoveredTopic) -> None:
        channels[topic.channel_id] = writer.add_channel(
            topic.topic, topic.msgtype, topic.offered_qos, topic.serialization_format
        )
        names[topic.channel_id] = topic.topic
        topics.setdefault(topic.topic, 0)

    def on_message(channel_id: int, log_ns: int, data: bytes) -> None:
        writer.write_channel(channels[channel_id], log_ns, data)
        topics[names[channel_id]] += 1

    with BagWriter(target) as writer:
        scan = scan_mcap(source, on_topic, on_message)
    return scan, topics


def ensure_readable(path: Path | str) -> Reindexed | None:
    """reindex() a bag that needs it (needs_reindex); None for a bag rosbags reads as it is."""
    return reindex(path) if needs_reindex(path) else None
