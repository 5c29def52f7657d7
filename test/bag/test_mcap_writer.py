"""loco_bag's own MCAP writer (loco_bag.mcap through BagWriter) against two independent readers,
rosbags' public Reader and the `mcap` package: every message as written (topic, type, QoS, log
time, bytes, order), one at a time or many at once (write_records), across chunk boundaries;
and the column reader's indexed path against its record-by-record scan."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from loco_bag.bag import BagError, BagWriter, ColumnReader, _mcap_batches, read_columns, reindex, scan_mcap
from loco_bag.mcap import MESSAGE_HEAD

STREAMS = ("motor_feedback", "imu", "torque_command")


def _payload(i: int, size: int) -> bytes:
    return b"\x00\x01\x00\x00" + bytes((i + k) % 251 for k in range(size - 4))


def _expected(messages: list[tuple[str, int, bytes]]) -> list[tuple[str, int, bytes]]:
    """What rosbags' Reader yields: log-time order, file order among equal times."""
    return sorted(messages, key=lambda m: m[1])


def _write(bag_dir: Path, chunk_bytes: int | None) -> list[tuple[str, int, bytes]]:
    """Single writes and batches (several sizes, a batch larger than a chunk) mixed; what was written, in order."""
    written: list[tuple[str, int, bytes]] = []
    with BagWriter(bag_dir, chunk_bytes=chunk_bytes) as bag:
        bag.add_topic("notch", bag_name="/loco1/notch")
        for batch in range(6):
            for i in range(5):  # one at a time
                t = 1_000_000 * (100 * batch + i)
                bag.write_raw(STREAMS[i % 3], t, _payload(i, 40 + 8 * (i % 3)))
                written.append((f"/{STREAMS[i % 3]}", t, _payload(i, 40 + 8 * (i % 3))))
            n = 300 if batch % 2 else 7  # then many at once, interleaved topics and sizes
            topics = [STREAMS[k % 3] if k % 50 else "notch" for k in range(n)]
            datas = [_payload(k, 24 + 12 * (k % 3) + (4 if topics[k] == "notch" else 0)) for k in range(n)]
            logs = [1_000_000 * (100 * batch + 10) + 1000 * (k // 3) for k in range(n)]
            sizes = np.array([len(d) for d in datas])
            bag.write_records(
                [bag.channel_id(t) for t in topics], logs, b"".join(datas), np.cumsum(sizes) - sizes, sizes
            )
            written += [("/loco1/notch" if t == "notch" else f"/{t}", log, d) for t, log, d in zip(topics, logs, datas)]
        assert bag.count == len(written)
    return written


@pytest.fixture(scope="module", params=[None, 2048], ids=["1MiB_chunks", "2KiB_chunks"])
def bag(request, tmp_path_factory):
    bag_dir = tmp_path_factory.mktemp("mcap") / "bag"
    return bag_dir, _write(bag_dir, request.param)


def test_rosbags_reads_every_message_as_written(bag):
    bag_dir, written = bag
    with Reader(bag_dir) as reader:
        got = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
        connections = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
    assert got == _expected(written)
    assert connections["/loco1/notch"] == ("loco_msgs/msg/NotchCommand", sum(1 for m in written if "notch" in m[0]))
    assert connections["/imu"] == ("sensor_msgs/msg/Imu", sum(1 for m in written if m[0] == "/imu"))


def test_the_mcap_package_reads_the_file_with_valid_crcs_and_summary(bag):
    from mcap.reader import make_reader

    bag_dir, written = bag
    with (bag_dir / "bag.mcap").open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        got = [
            (channel.topic, message.log_time, message.data)
            for _, channel, message in reader.iter_messages(log_time_order=False)
        ]
    assert got == written  # file order: the order of the writes
    stats = summary.statistics
    assert stats.message_count == len(written) and stats.chunk_count == len(summary.chunk_indexes)
    assert sum(stats.channel_message_counts.values()) == len(written)
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert all("offered_qos_profiles" in c.metadata for c in summary.channels.values())


def test_scan_mcap_sees_the_writes_in_file_order(bag):
    bag_dir, written = bag
    names: dict[int, str] = {}
    found: list[tuple[str, int, bytes]] = []
    scan = scan_mcap(
        bag_dir / "bag.mcap",
        lambda t: names.__setitem__(t.channel_id, t.topic),
        lambda c, t, d: found.append((names[c], t, bytes(d))),
    )
    assert scan.complete and found == written


def test_write_records_writes_what_write_raw_writes(tmp_path):
    """The same messages one at a time and in one batch: the same MCAP file byte for byte."""
    messages = [(STREAMS[k % 3], 1000 * k, _payload(k, 32 + 8 * (k % 2))) for k in range(500)]
    with BagWriter(tmp_path / "one" / "bag", chunk_bytes=4096) as one:
        for topic, t, data in messages:
            one.write_raw(topic, t, data)
    with BagWriter(tmp_path / "many" / "bag", chunk_bytes=4096) as many:
        sizes = np.array([len(d) for _, _, d in messages])
        many.write_records(
            [many.channel_id(t) for t, _, _ in messages],
            [t for _, t, _ in messages],
            b"".join(d for _, _, d in messages),
            np.cumsum(sizes) - sizes,
            sizes,
        )
    assert (tmp_path / "one" / "bag" / "bag.mcap").read_bytes() == (tmp_path / "many" / "bag" / "bag.mcap").read_bytes()


def test_the_column_reader_index_and_scan_agree(bag):
    """The chunks' message indexes and a scan of every record find the same messages."""
    bag_dir, _ = bag
    reader = ColumnReader(bag_dir, {"imu": None})
    channels = reader._channels
    counts = reader._channel_counts

    def flat(counted: dict[int, int]) -> list[tuple[int, int, bytes]]:
        return [
            (c, int(m.log_ns[i]), bytes(m.payload(i)))
            for batch in _mcap_batches(bag_dir / "bag.mcap", channels, counted)
            for c, m in batch.items()
            for i in range(len(m))
        ]

    indexed = flat(counts)
    assert indexed and indexed == flat({c: n + 1 for c, n in counts.items()})  # a count off: the scan


def test_a_torn_batch_written_bag_is_recovered_chunk_by_chunk(tmp_path):
    bag_dir = tmp_path / "bag"
    writer = BagWriter(bag_dir, chunk_bytes=2048).__enter__()
    n = 400
    sizes = np.full(n, 48)
    writer.write_records(
        [writer.channel_id(STREAMS[k % 3]) for k in range(n)],
        1000 * np.arange(n),
        b"".join(_payload(k, 48) for k in range(n)),
        48 * np.arange(n),
        sizes,
    )
    writer.flush()
    whole = (bag_dir / "bag.mcap").stat().st_size
    writer.write_raw("imu", 10**9, _payload(0, 48))
    writer._open().abort()  # killed: no summary, no footer, no metadata.yaml
    with (bag_dir / "bag.mcap").open("ab") as f:
        f.write(b"\x06" + struct.pack("<Q", 5000) + b"\x00" * 100)  # a torn chunk after the last whole one
    rebuilt = reindex(bag_dir)
    assert rebuilt.scan.messages == n and rebuilt.scan.readable_bytes == whole
    with Reader(bag_dir) as reader:
        got = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    assert got == [(f"/{STREAMS[k % 3]}", 1000 * k, _payload(k, 48)) for k in range(n)]


def test_a_bad_message_index_is_one_error(tmp_path):
    bag_dir = tmp_path / "bag"
    with BagWriter(bag_dir) as bag:
        for k in range(10):
            bag.write_raw("imu", k, _payload(k, 40))
    mcap = bag_dir / "bag.mcap"
    data = bytearray(mcap.read_bytes())
    first_message = data.index(b"\x05" + struct.pack("<Q", 22 + 40))
    data[first_message + 9 : first_message + 11] = struct.pack("<H", 99)  # another channel id
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagError, match="does not match its index"):
        read_columns(bag_dir, {"imu": ["linear_acceleration.x"]})


def test_write_records_checks_its_channels(tmp_path):
    with BagWriter(tmp_path / "bag") as bag:
        with pytest.raises(BagError, match="does not declare"):
            bag.write_records([7], [0], b"\x00" * 8, [0], [8])
        with pytest.raises(BagError, match="unknown topic"):
            bag.channel_id("no_such_topic")
    assert MESSAGE_HEAD.size == 31
