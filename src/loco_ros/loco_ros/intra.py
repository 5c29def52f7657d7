"""In-process delivery between the nodes of one process: rclcpp's intra-process communication, for rclpy.

rclpy has none: a sample between two nodes of one container still goes through Fast DDS (a
serialised copy into the reader's history) and the executor (an event and a take per
sample), which is most of a composed 1 kHz period (docs/benchmarks.md). Here a publisher and
a subscription of the same topic in one process meet in the process's `Bus`:
- publish() hands the CDR bytes to the local subscriptions' queues, with the topic's QoS:
  keep last `depth`; transient local keeps the last samples for subscriptions made later;
- the process's spin loop (loco_ros.process.spin) calls their callbacks in publish order,
  ahead of anything else;
- the DDS write still happens when a subscriber outside the process is matched (a recorder
  in its own process, `ros2 topic echo`) or the topic is latched, after the local work that
  is queued (at once when none is); a stream with no outside subscriber costs no DDS write.
The nodes do not change: they make their endpoints through loco_ros.node_helpers, which use
the bus when the process has one (loco_ros.process installs it; a node spun by some other
executor gets plain DDS endpoints).

Rules (docs/interfaces.md lists where they depart from ROS 2's semantics):
- A subscription to a topic that has a publisher in this process takes its samples from that
  publisher only (its DDS reader is not made, or is removed when the local publisher
  appears, and made again when the last local publisher goes), as rclcpp's
  ignore_local_publications does for the DDS copy; a second publisher of that topic in
  another process is then not heard. Every topic of this graph has one publisher.
- Of a topic's QoS, local delivery honours depth (keep last) and durability (transient local);
  reliability, deadline, lifespan and liveliness do not apply in-process.
- Priority: foreground samples first (the sensor-to-command path), then a `call_at` that is
  due (the PCC tick); DDS writes and `background` subscriptions (the composed recorder) when
  neither waits, or once LOW_PRIORITY_BACKLOG of them wait (lock-step, where the foreground
  never empties).
- One thread: callbacks run on the spinning thread. A publish from another thread (the PCC
  bridge's receive thread) queues and wakes the executor.
- `call_at(due_ns, fn)`: fn on the spinning thread at due_ns, spin-waiting the last stretch
  (the real-time PCC tick); DDS writes and recording are done first, in the wait.
- The executor is polled every POLL_EXECUTOR_NS while the bus is busy. With calls at a time
  pending (real time), a due poll waits for a stretch of at least POLL_SLACK_NS before the next
  one, as long as POLL_DEFER_NS: a spin_once then does not fall between a sample
  and its command.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from collections import deque
from typing import Any, Callable

from rclpy.serialization import serialize_message

LOW_PRIORITY_BACKLOG = 32
"""Queued DDS writes or background samples that are served even while foreground work waits."""
POLL_EXECUTOR_NS = 1_000_000
"""While the bus is busy, the executor (timers, samples from other processes) is polled this often."""
POLL_SLACK_NS = 400_000
"""Real time: a due poll waits for a wait this long before the next call at a time (the slack after a command)."""
POLL_DEFER_NS = 5_000_000
"""Real time: how long past its time a poll may wait for such a slack."""
SPIN_AHEAD_NS = 2_000_000
"""A call_at this close is spin-waited for; a later one lets the executor sleep until then."""
IDLE_TIMEOUT_S = 0.1
SUBSCRIBER_COUNT_TTL_NS = 50_000_000
"""How long a publisher trusts its DDS matched-subscriber count (graph changes are rare; the call costs µs)."""


def install(context) -> "Bus":
    """Give a process's context its bus (loco_ros.process, before the nodes are made)."""
    bus = Bus()
    context.loco_bus = bus
    return bus


def bus_of(node) -> "Bus | None":
    return getattr(node.context, "loco_bus", None)


def release(publisher):
    """The DDS publisher of `publisher`, taken off its bus (to destroy it); any other publisher as it is."""
    if isinstance(publisher, LocalPublisher):
        publisher.bus._remove_publisher(publisher)
        return publisher.dds
    return publisher


def destroy_subscription(node, subscription) -> None:
    """node.destroy_subscription for a subscription made by loco_ros.node_helpers, with or without the bus."""
    if isinstance(subscription, LocalSubscription):
        subscription.destroy()
    else:
        node.destroy_subscription(subscription)


def _noop() -> None:
    pass


class LocalPublisher:
    """A DDS publisher behind the bus; publish() takes a message or its CDR bytes, as rclpy's does."""

    def __init__(self, bus: "Bus", dds, latched_depth: int | None):
        self.bus, self.dds = bus, dds
        self.topic_name: str = dds.topic_name
        self.latched = latched_depth is not None
        self.lifecycle = hasattr(dds, "is_activated")
        self._count, self._counted_at = 0, -SUBSCRIBER_COUNT_TTL_NS
        bus._add_publisher(self, latched_depth)

    def publish(self, msg: Any) -> None:
        self.bus.publish(self, msg)

    def __getattr__(self, name: str) -> Any:  # qos_profile, handle, ...: the DDS publisher's
        return getattr(self.dds, name)

    def get_subscription_count(self) -> int:
        return self.dds.get_subscription_count() + len(self.bus.subscriptions.get(self.topic_name, ()))

    def outside_subscribers(self) -> bool:
        now = time.perf_counter_ns()
        if now - self._counted_at > SUBSCRIBER_COUNT_TTL_NS:
            self._count, self._counted_at = self.dds.get_subscription_count(), now
        return self._count > 0


class LocalSubscription:
    """A subscription fed by the bus (and by DDS while its topic has no publisher in this process)."""

    def __init__(
        self,
        bus: "Bus",
        node,
        topic_name: str,
        deliver: Callable[[bytes], None],
        depth: int,
        background: bool,
        make_reader: Callable[[], Any],
    ):
        self.bus, self.node, self.topic_name = bus, node, topic_name
        self.deliver = deliver
        self.buffer: deque[bytes] = deque(maxlen=max(1, depth))
        self.background = background
        self.make_reader = make_reader
        self.dds = None
        bus._add_subscription(self)

    def get_publisher_count(self) -> int:
        return self.bus.publishers.get(self.topic_name, 0) + (self.dds.get_publisher_count() if self.dds else 0)

    def drop_reader(self) -> None:
        if self.dds is not None:
            self.node.destroy_subscription(self.dds)
            self.dds = None

    def destroy(self) -> None:
        self.bus._remove_subscription(self)
        self.drop_reader()


class Bus:
    def __init__(self) -> None:
        self.subscriptions: dict[str, list[LocalSubscription]] = {}
        self.publishers: dict[str, int] = {}
        self.latched: dict[str, deque[bytes]] = {}
        self.foreground: deque[LocalSubscription] = deque()
        self.background: deque[LocalSubscription] = deque()
        self.outbound: deque[tuple[Any, Any]] = deque()
        self.timed: list[tuple[int, int, Callable[[], None]]] = []
        self._order = itertools.count()
        self.thread = threading.get_ident()
        self.executor = None
        self.stop_requested = False  # set by a signal (loco_ros.process): the loop ends after this callback

    # ------------------------------------------------------------ endpoints
    def _add_publisher(self, pub: LocalPublisher, latched_depth: int | None) -> None:
        topic = pub.topic_name
        self.publishers[topic] = self.publishers.get(topic, 0) + 1
        if latched_depth is not None:
            self.latched.setdefault(topic, deque(maxlen=max(1, latched_depth)))
        for sub in self.subscriptions.get(topic, ()):
            sub.drop_reader()

    def _remove_publisher(self, pub: LocalPublisher) -> None:
        topic = pub.topic_name
        self.publishers[topic] -= 1
        if not self.publishers[topic]:  # no local publisher left: other processes' are heard again
            for sub in self.subscriptions.get(topic, ()):
                if sub.dds is None:
                    sub.dds = sub.make_reader()

    def _add_subscription(self, sub: LocalSubscription) -> None:
        self.subscriptions.setdefault(sub.topic_name, []).append(sub)
        if not self.publishers.get(sub.topic_name):
            sub.dds = sub.make_reader()
        for data in self.latched.get(sub.topic_name, ()):
            self._queue(sub, data)

    def _remove_subscription(self, sub: LocalSubscription) -> None:
        subs = self.subscriptions.get(sub.topic_name, [])
        if sub in subs:
            subs.remove(sub)

    # ------------------------------------------------------------ publishing
    def publish(self, pub: LocalPublisher, msg: Any) -> None:
        if pub.lifecycle and not pub.dds.is_activated:  # a lifecycle publisher drops while inactive
            return
        subs = self.subscriptions.get(pub.topic_name)
        if subs or pub.latched:
            data = msg if isinstance(msg, bytes) else serialize_message(msg)
            if pub.latched:
                self.latched[pub.topic_name].append(data)
            for sub in subs or ():
                self._queue(sub, data)
        if pub.latched or pub.outside_subscribers():
            if self.foreground or self.outbound:  # after the local work (and in order with earlier writes)
                self.outbound.append((pub.dds, msg))
            else:
                pub.dds.publish(msg)
        if threading.get_ident() != self.thread and self.executor is not None:
            self.executor.create_task(_noop)  # wake the spinning thread

    def _queue(self, sub: LocalSubscription, data: bytes) -> None:
        sub.buffer.append(data)  # keep last depth: the oldest falls out
        (self.background if sub.background else self.foreground).append(sub)

    def call_at(self, due_ns: int, fn: Callable[[], None]) -> None:
        heapq.heappush(self.timed, (due_ns, next(self._order), fn))

    # ------------------------------------------------------------ the spinning thread
    def bind(self, executor) -> None:
        self.executor, self.thread = executor, threading.get_ident()

    def run(self) -> float:
        """Do the queued in-process work; returns how long the executor may then block, s (0: poll it)."""
        clock = time.perf_counter_ns
        poll_at = clock() + POLL_EXECUTOR_NS
        fg, bg, out = self.foreground, self.background, self.outbound
        while True:
            if len(out) > LOW_PRIORITY_BACKLOG or len(bg) > LOW_PRIORITY_BACKLOG:
                self._low_priority()
            if fg:
                _dispatch(fg.popleft())
            elif self.timed and self.timed[0][0] <= clock():  # a due tick goes before the background
                heapq.heappop(self.timed)[2]()
            elif out or bg:
                self._low_priority()
            elif self.timed:
                due = self.timed[0][0]
                wait = due - clock()
                if wait > SPIN_AHEAD_NS:
                    return (wait - SPIN_AHEAD_NS) * 1e-9
                if wait > POLL_SLACK_NS and clock() >= poll_at:  # the executor's turn: in the slack
                    return 0.0
                while clock() < due and not fg and not self.stop_requested:  # fg: from another thread
                    pass
                if self.stop_requested:
                    return 0.0
                if not fg:
                    heapq.heappop(self.timed)[2]()
            else:
                return IDLE_TIMEOUT_S
            if self.stop_requested or clock() >= poll_at + (POLL_DEFER_NS if self.timed else 0):
                return 0.0

    def _low_priority(self) -> None:
        if self.outbound:
            dds, msg = self.outbound.popleft()
            dds.publish(msg)
        if self.background:
            _dispatch(self.background.popleft())

    def finish_queued(self) -> None:
        """When the loop has stopped: the samples queued for background subscriptions (the composed
        recorder's last ones) and the DDS writes still waiting; foreground work is dropped (in
        lock-step it would go on period after period). DDS writes fail quietly once the context is down.
        """
        while self.background:
            _dispatch(self.background.popleft())
        self.foreground.clear()
        while self.outbound:
            dds, msg = self.outbound.popleft()
            try:
                dds.publish(msg)
            except Exception:  # the context is already shut down (a node's fatal error)
                self.outbound.clear()


def _dispatch(sub: LocalSubscription) -> None:
    if sub.buffer:  # empty: the sample was replaced by a newer one (keep last) before its turn
        sub.deliver(sub.buffer.popleft())
