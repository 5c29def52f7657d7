"""Looking at a running graph from outside it: an rclpy node of its own on the graph's ROS domain.

Used by `loco run` for its status line (GraphStatus) and by `loco topic echo|hz`. Each LiveGraph
has its own rclpy context (no global rclpy.init, no signal handlers: the command keeps Ctrl-C),
no rosout and no parameter services. Streams are read BEST_EFFORT: a reliable writer serves
such a reader without waiting for its acknowledgements, so a slow reader here never holds the
graph back.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable

from loco_core.errors import LocoError

GRAPH_INFO = "graph.json"
"""DIR/logs/graph.json: the ROS domain and launcher pid of a `loco run` (loco_launch.graph writes it)."""
MAX_DOMAIN_ID = 232
"""The largest ROS_DOMAIN_ID the default DDS port mapping allows."""


class LiveError(LocoError):
    """No graph to look at (a finished run, a bad domain, an unknown topic): one line."""


def check_domain(domain_id: int) -> int:
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise LiveError(f"--domain {domain_id}: a ROS domain id is 0..{MAX_DOMAIN_ID}")
    return domain_id


def write_graph_info(log_dir: Path, domain_id: int) -> Path:
    path = Path(log_dir) / GRAPH_INFO
    path.write_text(json.dumps({"domain_id": domain_id, "pid": os.getpid(), "started_unix": time.time()}) + "\n")
    return path


def run_domain(run_dir: Path) -> int:
    """The ROS domain of the `loco run` writing `run_dir`, while it runs; LiveError otherwise."""
    path = Path(run_dir) / "logs" / GRAPH_INFO
    if not path.is_file():
        raise LiveError(f"{run_dir}: no {Path('logs') / GRAPH_INFO} (not the --out directory of a `loco run`)")
    try:
        info = json.loads(path.read_text())
        domain_id, pid = int(info["domain_id"]), int(info["pid"])
    except (ValueError, KeyError, TypeError) as error:
        raise LiveError(f"{path}: unreadable ({error})") from None
    if not _alive(pid):
        raise LiveError(
            f"{run_dir}: its `loco run` (pid {pid}, ROS domain {domain_id}) has finished; "
            f"its recording is in {Path(run_dir) / 'bag'} (`loco bag info`)"
        )
    return domain_id


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


GATED = frozenset({"/motor_feedback", "/estimate", "/estimate/full", "/torque_command"})
"""Topics whose publisher waits for a number of matched subscribers before its node starts (the sim or
bridge for motor_feedback, the estimator, the controller: loco_launch.graph's start-up order). A reader
from outside that matched before the graph's own would be counted as one of them, and the graph
could start before its last reader: such a topic is read only once the graph runs (wait_until_running)."""


class RunBegun:
    """Whether the graph's run has begun: a sim/status sample (the sim publishes it from its first period,
    after every wait) or, against a PCC, /diagnostics with published samples. Use as a context manager;
    `begun` turns true as the LiveGraph spins."""

    def __init__(self, live: "LiveGraph"):
        self.live, self.begun = live, False
        self.subscriptions = [
            live.subscribe("/sim/status", "loco_msgs/msg/SimStatus", self._on_status, qos=stream_qos(1)),
            live.subscribe(
                "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", self._on_diagnostics, qos=stream_qos(1)
            ),
        ]

    def _on_status(self, _data: bytes) -> None:
        self.begun = True

    def _on_diagnostics(self, data: bytes) -> None:
        msg = decode(data, "diagnostic_msgs/msg/DiagnosticArray")
        values = {kv.key: kv.value for status in msg.status for kv in status.values}
        if values.get("published", "0") not in ("", "0"):
            self.begun = True

    def __enter__(self) -> "RunBegun":
        return self

    def __exit__(self, *exc) -> None:
        for subscription in self.subscriptions:
            self.live.node.destroy_subscription(subscription)


def wait_until_running(live: "LiveGraph", timeout_s: float) -> None:
    """Return once the graph's run has begun (RunBegun); LiveError on timeout."""
    deadline = time.monotonic() + timeout_s
    with RunBegun(live) as run:
        while not run.begun:
            if time.monotonic() >= deadline:
                raise LiveError(
                    f"the graph on ROS domain {live.domain_id} has not begun its run within "
                    f"{timeout_s:g} s (no sim/status, no /diagnostics with samples)"
                )
            live.spin_for(0.1)


def stream_qos(depth: int):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def reader_qos(topic: str, depth: int):
    """Latched topics as the graph offers them (a late reader gets the value); the rest BEST_EFFORT."""
    from loco_core.topics import BY_NAME
    from loco_ros.qos import topic_qos

    entry = BY_NAME.get(topic.lstrip("/")) or BY_NAME.get(topic)
    if entry is not None and entry.qos == "latched":
        return topic_qos(entry.name)
    return stream_qos(depth)


class LiveGraph:
    """An rclpy node on `domain_id`; use as a context manager."""

    def __init__(self, domain_id: int, name: str = "loco_topic"):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.domain_id = check_domain(domain_id)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(
            f"{name}_{os.getpid()}", context=self.context, enable_rosout=False, start_parameter_services=False
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def __enter__(self) -> "LiveGraph":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=0.0)
        self.node.destroy_node()
        self.context.try_shutdown()

    def topic_types(self) -> dict[str, list[str]]:
        """Every topic on the domain with a publisher or subscriber (absolute names) and its types."""
        return {name: types for name, types in self.node.get_topic_names_and_types()}

    def subscribe(self, topic: str, type_name: str, callback: Callable[[Any], None], *, qos, raw: bool = True):
        from loco_ros.node_helpers import rclpy_types

        return self.node.create_subscription(rclpy_types(type_name), topic, callback, qos, raw=raw)

    @staticmethod
    def take_all(subscription, callback: Callable[[Any, dict], None], limit: int = 1000) -> int:
        """Every sample waiting in `subscription`'s reader, oldest first, to `callback(sample, info)` (info:
        rmw's source and received timestamps, ns), without waiting (what an executor does one sample per
        wait); returns how many."""
        taken = 0
        with subscription.handle:
            while taken < limit:
                sample = subscription.handle.take_message(subscription.msg_type, subscription.raw)
                if sample is None:
                    break
                callback(sample[0], sample[1])
                taken += 1
        return taken

    def spin_for(self, seconds: float) -> None:
        """Handle what arrives for `seconds` (at least one wait)."""
        end = time.monotonic() + seconds
        while True:
            self.executor.spin_once(timeout_sec=max(0.0, end - time.monotonic()))
            if time.monotonic() >= end:
                return


def _taken_by_hand(_data: bytes) -> None:
    """The callback of a reader whose samples are taken with LiveGraph.take_all, not by an executor."""


def decode(data: bytes, type_name: str) -> Any:
    from loco_bag.cdr import from_cdr

    return from_cdr(data, type_name)


class GraphStatus:
    """`loco run`'s status line, from a reader thread on the graph's domain.

    sim/status (100 Hz at 1 kHz: period, deadline misses, fallback flag; every sample, depth 100)
    or, with a PCC, /diagnostics (1 Hz: the link state and the bridge's counters), and in
    lock-step the newest `estimate` (speed, slip); all taken 10 times a second. `estimate` is
    subscribed once the run has begun (the first sim/status): a node waits for its outputs'
    subscribers before it starts, and an early reader here must not count as one of them. In
    real time the line leaves speed and slip out: the graph runs in one process there, and a
    reader outside it would cost the loop a DDS write of every estimate (measured 35 us a write
    on the loop's thread, where the composed graph otherwise writes none).
    """

    def __init__(self, label: str, *, duration_s: float | None, hil: bool, estimate: bool, line=None):
        from loco_offline.progress import StatusLine

        self.label, self.duration_s, self.hil, self.read_estimate = label, duration_s, hil, estimate
        self.line = line or StatusLine()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.period = 0
        self.misses = 0
        self.fallback_periods = 0
        self._fallback_active = False
        self._last_period = None
        self.sim_time_s: float | None = None
        self.link: dict[str, str] = {}
        self.link_state = ""
        self._estimate: bytes | None = None
        self._first_stamp_ns: int | None = None
        self._rate: tuple[float, int] | None = None
        self.periods_per_s: float | None = None
        self.error: str | None = None
        self._text = ""

    def start(self, domain_id: int) -> None:
        if not self.line.enabled:
            return
        self._thread = threading.Thread(target=self._run, args=(domain_id,), name="loco-status", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.line.close(self._text or None)
        if self.error and self.line.enabled:
            print(self.error, file=self.line.stream)

    # ------------------------------------------------------------ the reader thread
    def _run(self, domain_id: int) -> None:
        try:
            with LiveGraph(domain_id, "loco_status") as live:
                if self.hil:
                    first = live.subscribe(
                        "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", _taken_by_hand, qos=stream_qos(10)
                    )
                    readers = [(first, self._on_diagnostics)]
                else:
                    first = live.subscribe("sim/status", "loco_msgs/msg/SimStatus", _taken_by_hand, qos=stream_qos(100))
                    readers = [(first, self._on_status)]
                estimate = None
                # Woken 10 times a second, not by each sample: the newest estimate (depth 1) and every
                # sim/status since the last wake (depth 100) wait in their readers meanwhile.
                while not self._stop.wait(0.1):
                    for reader, handle in readers:
                        live.take_all(reader, handle)
                    if self.read_estimate and estimate is None and self._last_period is not None:
                        estimate = live.subscribe(
                            "estimate", "loco_msgs/msg/AdhesionEstimate", _taken_by_hand, qos=stream_qos(1)
                        )
                        readers.append((estimate, self._on_estimate))
                    self._draw()
                for reader, handle in readers:  # the end of the run, for the line's final state
                    live.take_all(reader, handle)
                self._draw()
        except Exception as error:  # the status line is a view: the run goes on without it
            self.error = f"status line stopped: {error}"

    def _on_status(self, data: bytes, info: dict) -> None:
        msg = decode(data, "loco_msgs/msg/SimStatus")
        period = int(msg.period)
        if self._last_period is not None and self._fallback_active:
            self.fallback_periods += max(0, period - self._last_period)
        self._fallback_active = bool(msg.fallback_active)
        self._last_period = self.period = period
        self.misses = int(msg.deadline_misses)
        self.sim_time_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self._count_rate(period, info)

    def _on_diagnostics(self, data: bytes, info: dict) -> None:
        from loco_bag.cdr import wire_types
        from loco_core.messages import diagnostic_level_names

        msg = decode(data, "diagnostic_msgs/msg/DiagnosticArray")
        if not msg.status:
            return
        status = msg.status[0]
        levels = diagnostic_level_names(wire_types)
        self.link_state = levels.get(int(status.level), str(status.level))
        self.link = {kv.key: kv.value for kv in status.values}
        self.link["message"] = status.message
        try:
            published = int(self.link.get("published", "0"))
        except ValueError:
            return
        if published:  # the PCC's time, from the newest sample, since the first one
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            self._first_stamp_ns = self._first_stamp_ns or stamp
            self.sim_time_s = (stamp - self._first_stamp_ns) * 1e-9
            self._count_rate(published, info)

    def _on_estimate(self, data: bytes, _info: dict) -> None:
        self._estimate = data

    def _count_rate(self, count: int, info: dict) -> None:
        """Periods per second over windows of at least 1 s of the publisher's own clock (the samples'
        source timestamps: they are taken in batches, so their arrival times would not do)."""
        now = info["source_timestamp"] * 1e-9
        if self._rate is None:
            self._rate = (now, count)
        elif now - self._rate[0] >= 1.0:
            self.periods_per_s = (count - self._rate[1]) / (now - self._rate[0])
            self._rate = (now, count)

    # ------------------------------------------------------------ the line
    def _draw(self) -> None:
        from loco_offline.progress import slip_text

        parts = [self.label]
        estimate = decode(self._estimate, "loco_msgs/msg/AdhesionEstimate") if self._estimate else None
        if self.hil:
            parts.append(f"link {self.link_state or 'waiting'}")
        if self.sim_time_s is None:
            self._text = f"{' | '.join(parts)} | starting the graph ({time.monotonic() - self.line.start:.0f} s)"
            if self.line.due():
                self.line.show(self._text)
            return
        duration = f"/{self.duration_s:.1f}" if self.duration_s else ""
        parts.append(f"{self.sim_time_s:.1f}{duration} s")
        if self.periods_per_s is not None:
            parts.append(f"{self.periods_per_s:.0f} periods/s")
        if self.hil:
            for key, label in (("lost", "lost"), ("pcc_fallback", "PCC fallback")):
                if key in self.link:
                    parts.append(f"{label} {self.link[key]}")
        else:
            parts += [f"misses {self.misses}", f"fallback {self.fallback_periods}"]
        if estimate is not None:
            parts += [f"{float(estimate.velocity):.2f} m/s", slip_text(estimate.slip_ratio)]
        self._text = " | ".join(parts)
        if self.line.due():
            self.line.show(self._text)
