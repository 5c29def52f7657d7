"""The graph's recorder: every recorded topic of loco_core.topics into an MCAP rosbag2.

    python -m loco_ros.recorder --out BAGDIR [--ros-args ...]

Subscribes raw (the CDR bytes go into the bag untouched) with each topic's QoS profile
(LATCHED for notch and scenario, STREAM otherwise), so it matches every publisher and gets
the latched ones however late it starts. As `ros2 bag record` does, each topic is recorded
under its resolved (absolute) name with the QoS profiles its publishers offer.

Log time: the message's **header stamp** (sample time; simulation time from the sim), read
straight from the CDR bytes; the headerless `scenario` String is logged at 0. So offline,
graph and replay bags line up on the same time axis, and a replay of a graph bag groups its
frames by log time.

SIGINT/SIGTERM: stop accepting new work, keep draining until no message has arrived for
DRAIN_QUIET_S (the publishers are still alive, so reliable samples still in flight arrive;
one the recorder missed while descheduled is resent after the writer's next heartbeat, 50 ms
with config/fastdds.xml), then close the bag (MCAP summary, metadata.yaml) and exit 0.

Crashes: the open MCAP chunk is closed and the file flushed to the OS whenever a chunk fills
(CHUNK_BYTES) and on a steady-clock timer every FLUSH_INTERVAL_S, so a recorder killed mid-run
(kill -9, or a crash of its process: the whole graph in the real-time layout) leaves a file
that lacks at most the samples of the last FLUSH_INTERVAL_S (and no metadata.yaml);
`loco bag reindex BAG` (or `loco report BAG`) rebuilds the bag from it. A flush costs no more
than the chunk close it makes (one more write(2) of the chunk's message index, a few µs).
"""

from __future__ import annotations

import argparse
import signal
import struct
import sys
import time
from pathlib import Path

from rclpy.clock import Clock, ClockType

from loco_core.topics import HEADERLESS, TOPIC_TYPES
from loco_ros import node_helpers as rc
from loco_bag.bag import BagWriter

DRAIN_QUIET_S = 0.5
DRAIN_MAX_S = 10.0
NODE_NAME = "loco_recorder"
CHUNK_BYTES = 16 * 1024
"""MCAP chunk size: small, so that a chunk's close fits in a PCC period's slack (loco_bag.bag.BagWriter)."""
FLUSH_INTERVAL_S = 1.0
"""At most this long between two flushes of the bag file (what a crash can lose; loco_bag.bag.BagWriter)."""


def header_stamp_ns(data: bytes) -> int:
    """builtin_interfaces/Time at the start of a CDR message that begins with a std_msgs/Header."""
    fmt = "<iI" if data[1] == 1 else ">iI"  # encapsulation: 0x0001 = CDR little endian
    sec, nanosec = struct.unpack_from(fmt, data, 4)
    return sec * 1_000_000_000 + nanosec


def offered_qos(node, topic_name: str) -> list:
    """The QoS profiles the publishers of a topic offer, in rosbags' form (as rosbag2 records them)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def duration(d) -> QosTime:
        ns = d.nanoseconds
        return QosTime(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    profiles = []
    for info in node.get_publishers_info_by_topic(topic_name):
        q = info.qos_profile
        profiles.append(
            Qos(
                history=QosHistory(int(q.history)),
                depth=int(q.depth),
                reliability=QosReliability(int(q.reliability)),
                durability=QosDurability(int(q.durability)),
                deadline=duration(q.deadline),
                lifespan=duration(q.lifespan),
                liveliness=QosLiveliness(int(q.liveliness)),
                liveliness_lease_duration=duration(q.liveliness_lease_duration),
                avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions),
            )
        )
    return profiles


class RecorderNode(rc.Node):
    """The recorder as a node: subscribes every recorded topic raw and writes the bag at `out`.

    Standalone (`main`, its own process: drains on SIGINT/SIGTERM) or as a component of
    loco_ros.container (`loco_ros.recorder:RecorderNode --ros-args -p out:=BAGDIR --`): in the
    container every sample reaches it by intra-process delivery, so no publisher pays for a
    hand-over to another process; `finish()` closes the bag when the container stops.
    """

    def __init__(self, **node_options) -> None:
        super().__init__(NODE_NAME, **node_options)
        out = rc.declare(self, "out", "", "bag directory to create (rosbag2, MCAP)")
        if not out:
            raise rc.NodeError("parameter out: the bag directory to create is required")
        self.bag: BagWriter | None = BagWriter(
            Path(out), chunk_bytes=CHUNK_BYTES, flush_interval_s=FLUSH_INTERVAL_S
        ).__enter__()
        self.counts = {topic: 0 for topic in TOPIC_TYPES}
        self.last_message = time.monotonic()
        self._recorded = {
            topic: rc.subscription(self, type_name, topic, self._writer(topic), raw=True, background=True)
            for topic, type_name in TOPIC_TYPES.items()
        }
        self._flush_timer = self.create_timer(
            FLUSH_INTERVAL_S, self._flush, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

    def _flush(self) -> None:
        """Every FLUSH_INTERVAL_S: what arrived since the last flush goes to the file, however few samples come."""
        if self.bag is not None:
            self.bag.flush()

    def _writer(self, topic: str):
        headerless = topic in HEADERLESS

        def on_message(data: bytes) -> None:
            if self.counts[topic] == 0:  # the first sample: its publishers are matched now
                name = self._recorded[topic].topic_name
                self.bag.add_topic(topic, bag_name=name, offered_qos=offered_qos(self, name) or None)
            self.bag.write_raw(topic, 0 if headerless else header_stamp_ns(data), data)
            self.counts[topic] += 1
            self.last_message = time.monotonic()

        return on_message

    def finish(self) -> None:
        """Close the bag (MCAP summary, metadata.yaml) and report the counts; once."""
        if self.bag is not None:
            self.bag.__exit__(None, None, None)
            self.bag = None
            rc.report_line({"node": NODE_NAME, "event": "stopped", "recorded": self.counts})


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    from loco_core.errors import LocoError
    from loco_ros.process import check_params_files, make_executor, rcl_message, report_cpu

    parser = argparse.ArgumentParser(prog="python -m loco_ros.recorder", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="bag directory to create")
    args = parser.parse_args(remove_ros_args(argv)[1:])

    stop = {"requested": False}

    def on_signal(signum, frame) -> None:
        stop["requested"] = True

    try:
        check_params_files(argv)
        # Our own handlers: rclpy's would shut the context down before the drain.
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except rc.NodeError as error:
        rc.fatal(NODE_NAME, str(error))
        return rc.EXIT_FATAL
    except Exception as error:
        rc.fatal(NODE_NAME, rcl_message(error, argv))
        return rc.EXIT_FATAL
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    node = None
    code = 0
    try:
        node = RecorderNode(parameter_overrides=[Parameter("out", value=str(args.out))])
        executor = make_executor()
        executor.add_node(node)
        print(f"{NODE_NAME}: recording {len(node.counts)} topics to {args.out}", flush=True)
        cpu_started, wall_started = time.process_time(), time.monotonic()
        while not stop["requested"]:
            executor.spin_once(timeout_sec=0.05)
        drain_until = time.monotonic() + DRAIN_MAX_S
        while time.monotonic() - node.last_message < DRAIN_QUIET_S and time.monotonic() < drain_until:
            executor.spin_once(timeout_sec=0.02)
        report_cpu([NODE_NAME], cpu_started, wall_started)
        executor.shutdown()
    except LocoError as error:
        rc.fatal(NODE_NAME, str(error))
        code = rc.EXIT_FATAL
    finally:
        if node is not None:
            node.finish()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
