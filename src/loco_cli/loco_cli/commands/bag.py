"""``loco bag reindex BAG`` and ``loco bag info BAG``: the project's stand-ins for `ros2 bag reindex` / `info`.

`reindex` rebuilds a bag whose writer died (kill -9, a crash: an MCAP without summary or footer
and no metadata.yaml, which rosbags refuses) from every whole chunk of its MCAP, keeping the
original as `<name>.mcap.orig` (loco_bag.bag.reindex). `info` prints what a bag holds, or, for
such a bag, what `reindex` would recover.
"""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "bag"
HELP = "bag tools: reindex (rebuild a bag whose recorder died), info (what a bag holds)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="bag_action", metavar="ACTION", required=True)
    reindex = actions.add_parser(
        "reindex",
        help="rebuild metadata.yaml and a complete MCAP of a bag whose writer died",
        description="Rebuild a bag whose writer died (no metadata.yaml, an MCAP without its footer) from "
        "every whole chunk of its MCAP; the original is kept as <name>.mcap.orig.",
    )
    reindex.add_argument("bag", type=Path, help="bag directory (e.g. out/run/bag)")
    info = actions.add_parser(
        "info",
        help="topics, types, counts, QoS and time span of a bag",
        description="What a bag holds, as `ros2 bag info` prints it; for a bag whose "
        "writer died, what `loco bag reindex` would recover.",
    )
    info.add_argument("bag", type=Path, help="bag directory (e.g. out/run/bag)")


def run(args: argparse.Namespace) -> int:
    action = {"reindex": reindex_bag, "info": bag_info}[args.bag_action]
    print("\n".join(action(args.bag)))
    return 0


def _check_directory(bag: Path) -> None:
    from loco_bag.bag import BagError, check_bag_path

    if not bag.is_dir():
        raise BagError(f"{bag}: no such bag directory")
    check_bag_path(bag)


def reindex_bag(bag: Path) -> list[str]:
    from loco_bag.bag import needs_reindex, reindex

    _check_directory(bag)
    if not needs_reindex(bag):
        return [f"{bag}: complete (metadata.yaml and MCAP summary); nothing to reindex"]
    return [reindex(bag).line()]


def bag_info(bag: Path) -> list[str]:
    from loco_bag.bag import needs_reindex

    _check_directory(bag)
    return _unindexed_info(bag) if needs_reindex(bag) else _indexed_info(bag)


def _indexed_info(bag: Path) -> list[str]:
    from rosbags.rosbag2 import Reader

    from loco_bag.bag import rosbags_errors

    with rosbags_errors(bag), Reader(bag) as reader:  # e.g. a metadata.yaml that is not a bag's: one line
        return _described(bag, reader)


def _described(bag: Path, reader) -> list[str]:
    """`ros2 bag info`'s lines of an open rosbags Reader."""
    import yaml

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    start = meta["starting_time"]["nanoseconds_since_epoch"]
    duration = meta["duration"]["nanoseconds"]
    size = sum(p.stat().st_size for p in bag.iterdir() if p.is_file())
    lines = [
        f"Bag:         {bag}",
        f"Files:       {', '.join(meta['relative_file_paths'])}",
        f"Bag size:    {_size(size)} (all files)",
        f"Storage id:  {meta['storage_identifier']}",
        f"ROS distro:  {meta.get('ros_distro')}",
        f"Duration:    {duration * 1e-9:.9f} s",
        f"Start:       {_when(start)}",
        f"End:         {_when(start + duration)}",
        f"Messages:    {reader.message_count}",
        f"Topics:      {len(reader.connections)} (streams with their mean rate over the bag's duration)",
    ]
    lines += [
        _topic_line(c.topic, c.msgtype, c.msgcount, c.ext.serialization_format, c.ext.offered_qos_profiles)
        + _rate(c.topic, c.msgcount, duration)
        for c in reader.connections
    ]
    return lines


def _when(ns: int) -> str:
    """A bag time as `ros2 bag info` prints it: the date (UTC) and the seconds (simulated runs start at 0)."""
    from datetime import datetime, timezone

    moment = datetime.fromtimestamp(ns // 1_000_000_000, timezone.utc)
    return f"{moment:%b %d %Y %H:%M:%S}.{ns % 1_000_000_000 // 1_000_000:03d} UTC ({ns * 1e-9:.9f} s)"


def _rate(topic: str, count: int, duration_ns: int) -> str:
    """A stream's mean rate (not of the latched topics, whose messages are events)."""
    from loco_core.topics import BY_NAME, relative_name

    entry = BY_NAME.get(relative_name(topic))
    if entry is not None and entry.qos != "stream" or count < 2 or duration_ns <= 0:
        return ""
    return f" | {(count - 1) / (duration_ns * 1e-9):.1f} Hz"


def _unindexed_info(bag: Path) -> list[str]:
    from loco_bag.bag import mcap_file, scan_mcap

    topics: dict[int, list] = {}

    def on_message(channel_id: int, log_ns: int, data: bytes) -> None:
        topics[channel_id][1] += 1

    scan = scan_mcap(mcap_file(bag), lambda topic: topics.setdefault(topic.channel_id, [topic, 0]), on_message)
    torn = f"; {scan.torn_bytes} bytes of a torn tail" if scan.torn_bytes else ""
    lines = [
        f"Bag:         {bag}",
        f"Not indexed: no metadata.yaml or MCAP summary (its writer died); `loco bag reindex {bag}` "
        f"recovers {scan.messages} messages from {scan.chunks} chunks{torn}",
        f"File:        {scan.path.name}, {_size(scan.size)}",
        "Topics (recoverable):",
    ]
    lines += [_topic_line(t.topic, t.msgtype, n, t.serialization_format, t.offered_qos) for t, n in topics.values()]
    return lines


def _topic_line(topic: str, msgtype: str, count: int, serialization: str, qos) -> str:
    profiles = (
        "; ".join(
            f"{q.reliability.name.lower()}, {q.durability.name.lower()}, {q.history.name.lower()} {q.depth}"
            for q in qos
        )
        or "none offered"
    )
    return f"  {topic} | {msgtype} | {count} messages | {serialization} | QoS: {profiles}"


def _size(n: int) -> str:
    return f"{n / 2**20:.2f} MiB" if n >= 2**20 else f"{n / 2**10:.1f} KiB"
