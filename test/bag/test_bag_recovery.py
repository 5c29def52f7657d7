"""A bag whose writer died: loco_bag.bag.reindex recovers every message of every whole chunk.

Truncated copies of a bag (each a prefix of the file, which is what a writer killed at that
moment leaves, since it only appends) are rebuilt and read back with rosbags; the expected
messages come from the chunk boundaries an independent MCAP reader (the `mcap` package) finds
in the complete file, and the same reader's streaming pass over the truncated file agrees.
A writer in a subprocess killed with SIGKILL shows the flush interval's bound; the real
recorder killed in both process layouts shows the whole path, `loco report` included.
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import textwrap
import time
from collections import Counter
from pathlib import Path

import pytest
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader

from loco_bag.bag import BagError, BagWriter, needs_reindex, reindex, scan_mcap

ROOT = Path(__file__).resolve().parents[2]
NOTCH_QOS = Qos(
    history=QosHistory.KEEP_LAST,
    depth=7,
    reliability=QosReliability.BEST_EFFORT,
    durability=QosDurability.TRANSIENT_LOCAL,
    deadline=QosTime(sec=1, nsec=5),
    lifespan=QosTime(sec=0, nsec=0),
    liveliness=QosLiveliness.AUTOMATIC,
    liveliness_lease_duration=QosTime(sec=0, nsec=0),
    avoid_ros_namespace_conventions=False,
)
STREAMS = ("motor_feedback", "imu", "torque_command")


def _payload(i: int) -> bytes:
    return b"\x00\x01\x00\x00" + i.to_bytes(4, "little") * (10 + i % 23)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A closed bag of 600 messages in 2 KiB chunks: (bag dir, [(topic, log ns, data, chunk number)], chunk ends)."""
    from mcap.reader import make_reader

    bag_dir = tmp_path_factory.mktemp("recovery") / "bag"
    messages = []
    with BagWriter(bag_dir, chunk_bytes=2048) as bag:
        bag.add_topic("notch", bag_name="/loco1/notch", offered_qos=[NOTCH_QOS])
        for i in range(600):
            topic = "notch" if i % 97 == 0 else STREAMS[i % 3]
            chunk = bag.chunks  # the chunk this write goes into
            bag.write_raw(topic, 1_000_000 * i, _payload(i))
            name = "/loco1/notch" if topic == "notch" else f"/{topic}"
            messages.append((name, 1_000_000 * i, _payload(i), chunk))
    with (bag_dir / "bag.mcap").open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    ends = [c.chunk_start_offset + c.chunk_length for c in sorted(chunks, key=lambda c: c.chunk_start_offset)]
    starts = sorted(c.chunk_start_offset for c in chunks)
    assert len(ends) > 10 and messages[-1][3] == len(ends) - 1
    return bag_dir, messages, starts, ends


def _connections(bag: Path) -> dict[str, tuple]:
    with Reader(bag) as reader:
        return {
            c.topic: (c.msgtype, c.ext.serialization_format, tuple(c.ext.offered_qos_profiles))
            for c in reader.connections
        }


def _messages(bag: Path) -> list[tuple[str, int, bytes]]:
    with Reader(bag) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


def _streamed(path: Path) -> list[tuple[str, int, bytes]]:
    """What the `mcap` package's streaming reader gets from a (torn) file before it fails."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    channels, found = {}, []
    with path.open("rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    found.append((channels[record.channel_id], record.log_time, record.data))
        except Exception:  # the torn end: EndOfFile, a short read, ...
            pass
    return found


def _channels(path: Path) -> dict[str, tuple]:
    """Each channel of a (torn) file as the `mcap` package reads it: (type, encoding, offered QoS)."""
    from mcap.records import Channel, Schema
    from mcap.stream_reader import StreamReader
    from rosbags.rosbag2.metadata import parse_qos

    schemas, found = {}, {}
    with path.open("rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    found[record.topic] = (
                        schemas[record.schema_id],
                        record.message_encoding,
                        tuple(parse_qos(record.metadata["offered_qos_profiles"])),
                    )
        except Exception:
            pass
    return found


def _cut_copy(source: Path, target: Path, size: int) -> Path:
    target.mkdir(parents=True)
    (target / "bag.mcap").write_bytes((source / "bag.mcap").read_bytes()[:size])
    return target


CUTS = {
    "magic_and_header_only": lambda starts, ends: starts[0],
    "mid_first_chunk": lambda starts, ends: starts[0] + (ends[0] - starts[0]) // 2,
    "at_a_chunk_end": lambda starts, ends: ends[2],
    "mid_record_head": lambda starts, ends: ends[2] + 4,  # inside the next record's opcode+length
    "mid_message_index": lambda starts, ends: ends[2] + 14,  # inside the message index after chunk 2
    "mid_chunk_record": lambda starts, ends: starts[5] + 30,
    "last_chunk_short_by_a_byte": lambda starts, ends: ends[-1] - 1,
    "all_chunks_no_summary": lambda starts, ends: ends[-1],
}


@pytest.mark.parametrize("cut", CUTS)
def test_truncated_bag_recovers_every_message_of_every_whole_chunk(written, tmp_path, cut):
    bag_dir, messages, starts, ends = written
    size = CUTS[cut](starts, ends)
    torn = _cut_copy(bag_dir, tmp_path / "bag", size)
    expected = [(topic, t, data) for topic, t, data, chunk in messages if ends[chunk] <= size]
    assert needs_reindex(torn)

    result = reindex(torn)

    assert result.scan.messages == len(expected) and not result.scan.complete
    assert result.scan.readable_bytes <= size and result.original == torn / "bag.mcap.orig"
    assert result.original.read_bytes() == (bag_dir / "bag.mcap").read_bytes()[:size]  # kept as it was
    assert not needs_reindex(torn) and not (torn / ".reindex").exists()
    recovered = _messages(torn)
    assert sorted(recovered, key=lambda m: m[1]) == expected
    assert sorted(_streamed(result.original), key=lambda m: m[1]) == expected  # an independent reader agrees
    original = _connections(bag_dir)
    rebuilt = _connections(torn)
    assert {topic for topic, _, _ in expected} <= set(rebuilt)
    for topic, connection in rebuilt.items():  # type, format, QoS survive
        assert connection == original[topic], topic
    with Reader(torn) as reader:
        assert reader.message_count == len(expected)


def test_unclosed_bag_with_summary_but_no_metadata_recovers_everything(written, tmp_path):
    bag_dir, messages, _, _ = written
    torn = _cut_copy(bag_dir, tmp_path / "bag", (bag_dir / "bag.mcap").stat().st_size)
    result = reindex(torn)
    assert result.scan.complete and result.scan.messages == len(messages) and result.scan.torn_bytes == 0
    assert result.scan.readable_bytes < (bag_dir / "bag.mcap").stat().st_size  # the summary is not read
    assert sorted(_messages(torn), key=lambda m: m[1]) == [m[:3] for m in messages]
    assert result.topics == dict(Counter(topic for topic, _, _, _ in messages))


def test_complete_bag_needs_no_reindex(written):
    assert not needs_reindex(written[0])


@pytest.mark.parametrize("size", [0, 3])
def test_a_file_cut_inside_the_magic_is_an_empty_bag(written, tmp_path, size):
    torn = _cut_copy(written[0], tmp_path / "bag", size)
    assert reindex(torn).scan.messages == 0
    assert _messages(torn) == [] and _connections(torn) == {}


def test_not_an_mcap_is_a_one_line_error(tmp_path):
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "bag.mcap").write_bytes(b"SQLite format 3\x00" + bytes(100))
    with pytest.raises(BagError, match="not an MCAP file"):
        reindex(tmp_path / "bag")
    assert sorted(p.name for p in (tmp_path / "bag").iterdir()) == ["bag.mcap"]


def test_a_second_original_is_refused(written, tmp_path):
    torn = _cut_copy(written[0], tmp_path / "bag", written[3][4])
    (torn / "bag.mcap.orig").write_bytes(b"older")
    with pytest.raises(BagError, match="already exists"):
        reindex(torn)


def test_scan_counts_without_writing(written, tmp_path):
    bag_dir, messages, starts, ends = written
    torn = _cut_copy(bag_dir, tmp_path / "bag", ends[4] + 3)
    scan = scan_mcap(torn / "bag.mcap")
    assert scan.chunks == 5 and scan.messages == sum(1 for m in messages if m[3] < 5)
    assert scan.readable_bytes < ends[4] + 3 and scan.torn_bytes > 0
    assert sorted(torn.iterdir()) == [torn / "bag.mcap"]


# ---------------------------------------------------------------- the flush interval, with a real SIGKILL
WRITER = textwrap.dedent("""
    import sys, time
    from loco_bag.bag import BagWriter
    interval = None if sys.argv[2] == "none" else float(sys.argv[2])
    bag = BagWriter(sys.argv[1], chunk_bytes=1 << 20, flush_interval_s=interval).__enter__()
    print("writing", flush=True)
    while True:
        bag.write_raw("torque_command", time.monotonic_ns(), b"\\x00\\x01\\x00\\x00" + bytes(60))
        time.sleep(0.02)
""")


def _kill_writer(bag: Path, interval: str, run_s: float) -> int:
    """Start a writer of one small message per 20 ms, SIGKILL it after `run_s`; the kill time (monotonic ns)."""
    child = subprocess.Popen([sys.executable, "-c", WRITER, str(bag), interval], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "writing"
        time.sleep(run_s)
        killed_ns = time.monotonic_ns()
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(10)
    assert child.returncode == -signal.SIGKILL
    return killed_ns


def test_sigkilled_writer_loses_at_most_the_flush_interval(tmp_path):
    interval_s = 0.5
    killed_ns = _kill_writer(tmp_path / "bag", str(interval_s), 2.5)
    assert not (tmp_path / "bag" / "metadata.yaml").exists() and needs_reindex(tmp_path / "bag")
    result = reindex(tmp_path / "bag")
    stamps = [t for _, t, _ in _messages(tmp_path / "bag")]
    assert stamps == sorted(stamps) and len(stamps) == result.scan.messages
    # the last flush was at most interval_s + one write period (20 ms) + scheduling slack before the kill
    assert stamps and killed_ns - stamps[-1] <= (interval_s + 0.25) * 1e9, (killed_ns - stamps[-1]) / 1e9
    assert len(stamps) >= (2.5 - interval_s - 0.25) / 0.02 * 0.5  # even at half the write rate


def test_without_the_interval_a_sigkilled_writer_leaves_nothing(tmp_path):
    """The control: the same writer with 1 MiB chunks and no interval never closed a chunk."""
    _kill_writer(tmp_path / "bag", "none", 1.0)
    assert reindex(tmp_path / "bag").scan.messages == 0


# ---------------------------------------------------------------- the recorder, killed in both layouts
RECORDER_ARGV = {
    "own_process": lambda bag: ["-m", "loco_ros.recorder", "--out", str(bag)],
    "container": lambda bag: [
        "-m",
        "loco_ros.container",
        "loco_ros.recorder:RecorderNode",
        "--ros-args",
        "-p",
        f"out:={bag}",
        "--",
    ],
}


@pytest.mark.parametrize("layout", RECORDER_ARGV)
def test_recorder_flushes_a_slow_stream_on_its_timer(tmp_path, rclpy_context, layout):
    """15 samples at 5 Hz fill no chunk; after the last, only the timer can flush them before the kill."""
    import rclpy
    from loco_msgs.msg import TorqueCommand

    from loco_ros.qos import STREAM
    from loco_ros.recorder import FLUSH_INTERVAL_S

    bag = tmp_path / "bag"
    recorder = subprocess.Popen(
        [sys.executable, *RECORDER_ARGV[layout](bag)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    node = rclpy.create_node("slow_publisher", context=rclpy_context)
    executor = rclpy.executors.SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    try:
        publisher = node.create_publisher(TorqueCommand, "torque_command", STREAM)
        deadline = time.monotonic() + 60
        while publisher.get_subscription_count() < 1:
            assert time.monotonic() < deadline and recorder.poll() is None, recorder.stderr.read()
            executor.spin_once(timeout_sec=0.05)
        for i in range(15):
            msg = TorqueCommand()
            msg.header.stamp.sec = i + 1
            publisher.publish(msg)
            executor.spin_once(timeout_sec=0.2)
        time.sleep(FLUSH_INTERVAL_S + 0.7)
        recorder.send_signal(signal.SIGKILL)
        assert recorder.wait(10) == -signal.SIGKILL
    finally:
        if recorder.poll() is None:
            recorder.kill()
        executor.shutdown()
        node.destroy_node()
    assert not (bag / "metadata.yaml").exists()
    reindex(bag)
    assert [t for topic, t, _ in _messages(bag) if topic == "/torque_command"] == [(i + 1) * 10**9 for i in range(15)]


def _graph_scenario(directory: Path) -> Path:
    import yaml

    data = yaml.safe_load((ROOT / "config" / "scenarios" / "sec5_6.yaml").read_text())
    data["duration_s"] = 20.0  # longer than the test: the kill comes mid-run
    path = directory / "sec5_6_20s.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _wait_for_bytes(mcap: Path, size: int, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not (mcap.exists() and mcap.stat().st_size >= size):
        assert time.monotonic() < deadline, f"{mcap}: the recorder wrote no {size} bytes in {timeout_s} s"
        time.sleep(0.05)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("compose", "killed"),
    [("all", "loco_recorder"), ("all+recorder", "loco_container")],
    ids=["recorder_own_process", "recorder_composed_with_the_graph"],
)
def test_recorder_killed_mid_run_is_reindexed_by_loco_report(tmp_path, capsys, compose, killed):
    from loco_launch.graph import Graph, GraphConfig
    from loco_cli.main import main
    from loco_ros.recorder import FLUSH_INTERVAL_S

    out = tmp_path / "run"
    mcap = out / "bag" / "bag.mcap"
    with Graph(GraphConfig(scenario=_graph_scenario(tmp_path), out=out, mode="realtime", compose=compose)) as graph:
        _wait_for_bytes(mcap, 256 * 1024)  # samples are flowing: the PCC clock runs
        snapshot = tmp_path / "snapshot"
        snapshot.mkdir()
        shutil.copyfile(mcap, snapshot / "bag.mcap")  # what was on disk then: a prefix of the file
        time.sleep(FLUSH_INTERVAL_S + 0.5)
        graph.nodes[killed].process.send_signal(signal.SIGKILL)
        assert graph.nodes[killed].process.wait(10) == -signal.SIGKILL
    assert not (out / "bag" / "metadata.yaml").exists()
    flushed = scan_mcap(snapshot / "bag.mcap").messages

    capsys.readouterr()
    assert main(["report", str(out / "bag"), "--out", str(tmp_path / "report"), "--no-plots"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "reindexed" in lines[0] and "bag.mcap.orig" in lines[0] and "writer died" in lines[0]
    assert (tmp_path / "report" / "metrics.json").is_file()
    recovered = _messages(out / "bag")
    assert len(recovered) > flushed  # what came after the snapshot was flushed too
    # every message on disk at the snapshot, byte for byte; not as a prefix: the reader orders by log time (the
    # header stamp), and a latched sample (the notch, stamped 0) may reach the recorder after the first periods
    on_disk = Counter(_streamed(snapshot / "bag.mcap"))
    assert on_disk and not on_disk - Counter(recovered)
    connections = _connections(out / "bag")
    for topic in ("/scenario", "/notch", "/motor_feedback", "/imu", "/estimate", "/torque_command"):
        assert topic in connections, topic
    assert connections == _channels(out / "bag" / "bag.mcap.orig")  # type, format, offered QoS as recorded
    assert connections["/scenario"][2][0].durability == QosDurability.TRANSIENT_LOCAL
    assert connections["/motor_feedback"][2][0].reliability == QosReliability.RELIABLE
