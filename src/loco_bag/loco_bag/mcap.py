"""The MCAP container (https://mcap.dev/spec) as rosbag2 and rosbags write it: written and indexed here.

A file: the magic, a Header (profile `ros2`), then the data section: Schema and Channel records,
uncompressed Chunks of Message records, each Chunk followed by one MessageIndex per channel in
it; then DataEnd and the summary section (the Schemas, the Channels, a ChunkIndex per chunk, the
rosbag2 Metadata's index, Statistics), its SummaryOffsets, the Footer and the magic again.
Chunk CRCs are written (zlib, cheap); the data section's and the summary's CRC are 0 (not
computed, which the spec allows).

Messages go in one at a time (`write`) or many at once (`write_many`: the Message records of a
batch assembled with numpy from one payload buffer and the messages' offsets and sizes).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Mapping

import numpy as np
import numpy.typing as npt

MAGIC = b"\x89MCAP0\r\n"
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
MESSAGE_INDEX, CHUNK_INDEX, STATISTICS, METADATA, METADATA_INDEX, SUMMARY_OFFSET, DATA_END = (
    0x07,
    0x08,
    0x0B,
    0x0C,
    0x0D,
    0x0E,
    0x0F,
)
RECORD_HEAD = struct.Struct("<BQ")  # every record: opcode, content length, then the content
MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # a Message record's head: the above, channel, sequence, log, publish time
MESSAGE_FIELDS = 22  # a Message's content before its data
CHUNK_HEAD = struct.Struct("<QQQI")  # a Chunk's start and end time, uncompressed size and CRC
DEFAULT_CHUNK_BYTES = 1 << 20

MESSAGE_HEAD_DTYPE = np.dtype(
    [
        ("op", "u1"),
        ("length", "<u8"),
        ("channel", "<u2"),
        ("sequence", "<u4"),
        ("log_time", "<u8"),
        ("publish_time", "<u8"),
    ]
)  # packed: 31 bytes
IndexArray = npt.NDArray[np.int64]


def string(text: str) -> bytes:
    data = text.encode()
    return struct.pack("<I", len(data)) + data


def string_map(pairs: Mapping[str, str]) -> bytes:
    content = b"".join(string(key) + string(value) for key, value in pairs.items())
    return struct.pack("<I", len(content)) + content


def record(op: int, content: bytes) -> bytes:
    return RECORD_HEAD.pack(op, len(content)) + content


@dataclass
class _OpenChunk:
    """The Message records of the chunk being filled, and where each message is in them."""

    records: bytearray = field(default_factory=bytearray)
    singles: list[tuple[int, int, int]] = field(default_factory=list)
    """(channel, log time, offset) of the messages written one at a time since the last batch."""
    batches: list[tuple[IndexArray, IndexArray, IndexArray]] = field(default_factory=list)

    def index(self) -> tuple[IndexArray, IndexArray, IndexArray]:
        """Channel, log time and record offset of every message, in write order."""
        self._seal_singles()
        if len(self.batches) == 1:
            return self.batches[0]
        channels, logs, offsets = zip(*self.batches)
        return np.concatenate(channels), np.concatenate(logs), np.concatenate(offsets)

    def _seal_singles(self) -> None:
        if self.singles:
            table = np.array(self.singles, dtype=np.int64)
            self.batches.append((table[:, 0], table[:, 1], table[:, 2]))
            self.singles = []

    def add_batch(self, channels: IndexArray, logs: IndexArray, offsets: IndexArray) -> None:
        self._seal_singles()
        self.batches.append((channels, logs, offsets))


class McapWriter:
    """Writes an MCAP file as described above; `close(metadata)` finishes it (else it stays as a torn file)."""

    def __init__(self, path: Path, *, library: str, chunk_bytes: int = DEFAULT_CHUNK_BYTES):
        self.path = path
        self.chunk_bytes = chunk_bytes
        self._file: BinaryIO = path.open("xb")
        self._file.write(MAGIC + record(HEADER, string("ros2") + string(library)))
        self._summary_schemas: list[bytes] = []
        self._summary_channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._chunk = _OpenChunk()
        self.channel_counts: dict[int, int] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.chunks = 0

    # ------------------------------------------------------------------ declarations
    def add_schema(self, schema_id: int, name: str, encoding: str, data: str) -> None:
        self._declare(
            self._summary_schemas,
            record(SCHEMA, struct.pack("<H", schema_id) + string(name) + string(encoding) + string(data)),
        )

    def add_channel(
        self, channel_id: int, schema_id: int, topic: str, message_encoding: str, metadata: Mapping[str, str]
    ) -> None:
        self.channel_counts[channel_id] = 0
        self._declare(
            self._summary_channels,
            record(
                CHANNEL,
                struct.pack("<HH", channel_id, schema_id)
                + string(topic)
                + string(message_encoding)
                + string_map(metadata),
            ),
        )

    def _declare(self, summary: list[bytes], data: bytes) -> None:
        """In the data section at once (a torn file keeps it; its messages come in later chunks) and in the summary."""
        self._file.write(data)
        summary.append(data)

    # ------------------------------------------------------------------ messages
    @property
    def open_chunk_bytes(self) -> int:
        return len(self._chunk.records)

    def write(self, channel_id: int, log_ns: int, data: bytes | memoryview) -> None:
        chunk = self._chunk
        chunk.singles.append((channel_id, log_ns, len(chunk.records)))
        chunk.records += MESSAGE_HEAD.pack(MESSAGE, MESSAGE_FIELDS + len(data), channel_id, 0, log_ns, log_ns)
        chunk.records += data
        self.channel_counts[channel_id] += 1
        if len(chunk.records) >= self.chunk_bytes:
            self.close_chunk()

    def write_many(
        self,
        channels: npt.ArrayLike,
        log_ns: npt.ArrayLike,
        payload: bytes | memoryview | np.ndarray,
        offsets: npt.ArrayLike,
        sizes: npt.ArrayLike,
    ) -> None:
        """Messages `i` on channel `channels[i]` at `log_ns[i]` with data `payload[offsets[i]:offsets[i] + sizes[i]]`,
        in that order; the chunks close as `write` would close them (at `chunk_bytes`, after a whole message)."""
        channel = np.asarray(channels, dtype=np.int64)
        log = np.asarray(log_ns, dtype=np.int64)
        start = np.asarray(offsets, dtype=np.int64)
        size = np.asarray(sizes, dtype=np.int64)
        data = payload.view(np.uint8) if isinstance(payload, np.ndarray) else np.frombuffer(payload, dtype=np.uint8)
        for channel_id, count in zip(*np.unique(channel, return_counts=True)):
            self.channel_counts[int(channel_id)] += int(count)
        ends = np.cumsum(MESSAGE_HEAD.size + size)
        first = 0
        while first < channel.size:
            room = self.chunk_bytes - len(self._chunk.records)  # the message that reaches it still goes in
            base = ends[first - 1] if first else 0
            last = max(int(np.searchsorted(ends, base + room, side="left")) + 1, first + 1)
            last = min(last, int(channel.size))
            part = slice(first, last)
            self._append(channel[part], log[part], data, start[part], size[part])
            if len(self._chunk.records) >= self.chunk_bytes:
                self.close_chunk()
            first = last

    def _append(
        self, channel: IndexArray, log: IndexArray, data: npt.NDArray[np.uint8], start: IndexArray, size: IndexArray
    ) -> None:
        """The Message records of one run of messages onto the open chunk.

        Copied a strided block at a time: per channel, the messages whose places in the records
        and in `data` advance by the same steps (a topic's messages of a regular schedule) are one
        numpy view each side, so a batch costs a few numpy calls per channel, not per message."""
        chunk = self._chunk
        record_size = MESSAGE_HEAD.size + size
        at = np.cumsum(record_size) - record_size
        out = np.empty(int(record_size.sum()), dtype=np.uint8)
        for run in _strided_runs(channel, at, start, size):
            self._copy_run(out, run, channel, log, at, data, start, size)
        chunk.add_batch(channel, log, at + len(chunk.records))
        chunk.records += out.tobytes()

    @staticmethod
    def _copy_run(
        out: npt.NDArray[np.uint8],
        run: IndexArray,
        channel: IndexArray,
        log: IndexArray,
        at: IndexArray,
        data: npt.NDArray[np.uint8],
        start: IndexArray,
        size: IndexArray,
    ) -> None:
        first, n, width = int(run[0]), run.size, int(size[run[0]])
        out_step = int(at[run[1]] - at[first]) if n > 1 else 0
        data_step = int(start[run[1]] - start[first]) if n > 1 else 0
        heads = np.ndarray((n,), dtype=MESSAGE_HEAD_DTYPE, buffer=out, offset=int(at[first]), strides=(out_step,))
        heads["op"], heads["length"], heads["channel"], heads["sequence"] = (
            MESSAGE,
            MESSAGE_FIELDS + width,
            channel[first],
            0,
        )
        heads["log_time"] = heads["publish_time"] = log[run]
        if width:
            body = np.ndarray(
                (n, width), dtype=np.uint8, buffer=out, offset=int(at[first]) + MESSAGE_HEAD.size, strides=(out_step, 1)
            )
            body[...] = np.ndarray(
                (n, width), dtype=np.uint8, buffer=data, offset=int(start[first]), strides=(data_step, 1)
            )

    # ------------------------------------------------------------------ chunks and the file
    def close_chunk(self) -> None:
        """Write the open chunk (if it holds a message) and its message indexes."""
        chunk = self._chunk
        if not chunk.records:
            return
        self._chunk = _OpenChunk()
        channels, logs, offsets = chunk.index()
        first, last = int(logs.min()), int(logs.max())
        self.start_ns = first if self.start_ns is None else min(self.start_ns, first)
        self.end_ns = last if self.end_ns is None else max(self.end_ns, last)
        records = bytes(chunk.records)
        content = (
            CHUNK_HEAD.pack(first, last, len(records), zlib.crc32(records))
            + string("")
            + struct.pack("<Q", len(records))
        )
        chunk_start = self._file.tell()
        self._file.write(RECORD_HEAD.pack(CHUNK, len(content) + len(records)) + content)
        self._file.write(records)
        chunk_length = self._file.tell() - chunk_start
        indexes, index_offsets = _message_indexes(channels, logs, offsets, chunk_start + chunk_length)
        self._file.write(indexes)
        index_map = b"".join(struct.pack("<HQ", c, at) for c, at in index_offsets)
        self._chunk_indexes.append(
            record(
                CHUNK_INDEX,
                struct.pack("<QQQQ", first, last, chunk_start, chunk_length)
                + struct.pack("<I", len(index_map))
                + index_map
                + struct.pack("<Q", len(indexes))
                + string("")
                + struct.pack("<QQ", len(records), len(records)),
            )
        )
        self.chunks += 1

    def flush(self) -> None:
        """Close the open chunk and hand the file to the operating system (no fsync)."""
        self.close_chunk()
        self._file.flush()

    def close(self, metadata: Mapping[str, str]) -> None:
        """The open chunk, DataEnd, the summary (with a `rosbag2` Metadata record of `metadata`) and the Footer."""
        self.close_chunk()
        f = self._file
        metadata_start = f.tell()
        f.write(record(METADATA, string("rosbag2") + string_map(metadata)))
        metadata_length = f.tell() - metadata_start
        f.write(record(DATA_END, struct.pack("<I", 0)))
        summary_start = f.tell()
        groups = [
            (SCHEMA, self._summary_schemas),
            (CHANNEL, self._summary_channels),
            (CHUNK_INDEX, self._chunk_indexes),
            (
                METADATA_INDEX,
                [record(METADATA_INDEX, struct.pack("<QQ", metadata_start, metadata_length) + string("rosbag2"))],
            ),
            (STATISTICS, [self._statistics()]),
        ]
        offsets = []
        for op, records in groups:
            if records:
                start = f.tell()
                f.write(b"".join(records))
                offsets.append(record(SUMMARY_OFFSET, struct.pack("<BQQ", op, start, f.tell() - start)))
        summary_offset_start = f.tell()
        f.write(b"".join(offsets))
        f.write(record(FOOTER, struct.pack("<QQI", summary_start, summary_offset_start, 0)) + MAGIC)
        f.close()

    def abort(self) -> None:
        """Close the file as it is (a torn MCAP, what a killed writer leaves)."""
        self._file.close()

    def _statistics(self) -> bytes:
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(self.channel_counts.items()))
        return record(
            STATISTICS,
            struct.pack(
                "<QHIIIIQQ",
                sum(self.channel_counts.values()),
                len(self._summary_schemas),
                len(self._summary_channels),
                0,
                1,
                self.chunks,
                self.start_ns or 0,
                self.end_ns or 0,
            )
            + struct.pack("<I", len(counts))
            + counts,
        )


def _strided_runs(channel: IndexArray, at: IndexArray, start: IndexArray, size: IndexArray) -> list[IndexArray]:
    """The messages (indices) in runs of one channel and size whose record and data offsets each advance
    by a constant step (the data's not backwards): every message in exactly one run."""
    order = np.argsort(channel, kind="stable")
    c, a, s, w = channel[order], at[order], start[order], size[order]
    step_a, step_s = np.diff(a), np.diff(s)
    new = np.ones(order.size, dtype=bool)  # message k starts a run
    if order.size > 1:
        same = (c[1:] == c[:-1]) & (w[1:] == w[:-1]) & (step_s >= 0)
        steady = np.ones(order.size - 1, dtype=bool)
        steady[1:] = (step_a[1:] == step_a[:-1]) & (step_s[1:] == step_s[:-1])
        new[1:] = ~same | ~steady
    # a run's second message may join with a new step: the greedy split above keeps each run's steps equal
    return np.split(order, np.flatnonzero(new[1:]) + 1)


def _message_indexes(
    channels: IndexArray, logs: IndexArray, offsets: IndexArray, file_at: int
) -> tuple[bytes, list[tuple[int, int]]]:
    """The MessageIndex records of a chunk (one per channel, in order of first message, entries in write
    order) written from `file_at` on, and (channel, file offset) of each."""
    order = np.argsort(channels, kind="stable")
    ids, firsts, counts = np.unique(channels[order], return_index=True, return_counts=True)
    entries = np.empty((channels.size, 2), dtype="<u8")
    entries[:, 0], entries[:, 1] = logs[order], offsets[order]
    parts, where = [], []
    for k in np.argsort(order[firsts], kind="stable"):
        body = entries[firsts[k] : firsts[k] + counts[k]].tobytes()
        where.append((int(ids[k]), file_at))
        data = record(MESSAGE_INDEX, struct.pack("<HI", int(ids[k]), len(body)) + body)
        parts.append(data)
        file_at += len(data)
    return b"".join(parts), where


# ---------------------------------------------------------------- reading a chunk through its indexes
@dataclass(frozen=True)
class ChunkSpan:
    """One chunk as its ChunkIndex places it: where its record and its message indexes lie in the file."""

    start: int
    length: int
    index_offsets: dict[int, int]
    index_length: int
    compression: str
    records_size: int

    def message_counts(self) -> dict[int, int]:
        """Messages per channel, from where the message indexes (written back to back after the chunk) start."""
        starts = sorted((at, channel) for channel, at in self.index_offsets.items())
        ends = [at for at, _ in starts[1:]] + [self.start + self.length + self.index_length]
        return {channel: (end - at - RECORD_HEAD.size - 6) // 16 for (at, channel), end in zip(starts, ends)}


@dataclass
class Summary:
    """What a finished MCAP's summary section lists."""

    chunks: list[ChunkSpan] = field(default_factory=list)
    channels: dict[int, tuple[str, str]] = field(default_factory=dict)
    """Channel id -> (topic, schema name)."""
    message_counts: dict[int, int] | None = None
    """Messages per channel (the Statistics record), None without one."""


def read_summary(f: BinaryIO, file_size: int) -> Summary | None:
    """The summary of a finished MCAP; None if it has none (a torn file, a writer without one)."""
    if file_size < len(MAGIC) + 37:
        return None
    f.seek(file_size - 37)
    footer = f.read(37)
    if footer[:9] != RECORD_HEAD.pack(FOOTER, 20) or footer[29:] != MAGIC:
        return None
    summary_start, _, _ = struct.unpack_from("<QQI", footer, 9)
    if not summary_start or summary_start > file_size - 37:
        return None
    f.seek(summary_start)
    content = f.read(file_size - 37 - summary_start)
    found, schemas = Summary(), {}
    at = 0
    while at + RECORD_HEAD.size <= len(content):
        op, length = RECORD_HEAD.unpack_from(content, at)
        body = content[at + RECORD_HEAD.size : at + RECORD_HEAD.size + length]
        at += RECORD_HEAD.size + length
        if op == CHUNK_INDEX:
            found.chunks.append(_chunk_span(body))
        elif op == SCHEMA:
            schemas[struct.unpack_from("<H", body)[0]] = _strings(body, 2, 1)[0]
        elif op == CHANNEL:
            channel_id, schema_id = struct.unpack_from("<HH", body)
            found.channels[channel_id] = (_strings(body, 4, 1)[0], schemas.get(schema_id, ""))
        elif op == STATISTICS:
            (map_length,) = struct.unpack_from("<I", body, 42)
            found.message_counts = dict(struct.iter_unpack("<HQ", body[46 : 46 + map_length]))
    return found


def read_summary_chunks(f: BinaryIO, file_size: int) -> list[ChunkSpan] | None:
    """The chunks of a finished MCAP from its summary's ChunkIndex records; None if it has no summary."""
    summary = read_summary(f, file_size)
    return None if summary is None else summary.chunks


def _strings(content: bytes, at: int, n: int) -> list[str]:
    found = []
    for _ in range(n):
        (length,) = struct.unpack_from("<I", content, at)
        found.append(content[at + 4 : at + 4 + length].decode())
        at += 4 + length
    return found


def _chunk_span(content: bytes) -> ChunkSpan:
    _, _, start, length, map_length = struct.unpack_from("<QQQQI", content, 0)
    at = 36
    index_offsets = dict(struct.iter_unpack("<HQ", content[at : at + map_length]))
    at += map_length
    (index_length, compression_length) = struct.unpack_from("<QI", content, at)
    at += 12
    compression = content[at : at + compression_length].decode()
    at += compression_length
    _, records_size = struct.unpack_from("<QQ", content, at)
    return ChunkSpan(start, length, index_offsets, index_length, compression, records_size)


def chunk_records(f: BinaryIO, span: ChunkSpan) -> memoryview:
    """The (uncompressed) records of a chunk; ValueError if they are not what its index says."""
    f.seek(span.start)
    data = memoryview(f.read(span.length))
    op, _ = RECORD_HEAD.unpack_from(data, 0)
    _, _, size, crc = CHUNK_HEAD.unpack_from(data, RECORD_HEAD.size)
    (compression_length,) = struct.unpack_from("<I", data, RECORD_HEAD.size + CHUNK_HEAD.size)
    at = RECORD_HEAD.size + CHUNK_HEAD.size + 4 + compression_length
    (records_length,) = struct.unpack_from("<Q", data, at)
    records = data[at + 8 : at + 8 + records_length]
    if op != CHUNK or len(records) != size or size != records_length or (crc and zlib.crc32(records) != crc):
        raise ValueError("a chunk does not match its index")
    return records


def chunk_message_offsets(f: BinaryIO, span: ChunkSpan, channels: set[int]) -> dict[int, tuple[IndexArray, IndexArray]]:
    """Per wanted channel of the chunk: its messages' log times and record offsets (in the chunk's records),
    from the chunk's MessageIndex records (in log-time order there)."""
    f.seek(span.start + span.length)
    indexes = f.read(span.index_length)
    found = {}
    for channel, file_at in span.index_offsets.items():
        if channel not in channels:
            continue
        at = file_at - span.start - span.length
        op, length = RECORD_HEAD.unpack_from(indexes, at)
        channel_id, entries_length = struct.unpack_from("<HI", indexes, at + RECORD_HEAD.size)
        if op != MESSAGE_INDEX or channel_id != channel or entries_length + 6 != length:
            raise ValueError("a message index does not match its chunk index")
        entries = np.frombuffer(
            indexes, dtype="<u8", count=entries_length // 8, offset=at + RECORD_HEAD.size + 6
        ).reshape(-1, 2)
        found[channel] = (entries[:, 0].astype(np.int64), entries[:, 1].astype(np.int64))
    return found
