"""rclpy helpers shared by the graph's nodes: endpoints with their QoS, parameters, start-up, errors.

Nothing here knows physics or control; the nodes convert messages, parameters and
timers into calls of the ROS-free cores (loco_sim, loco_estimator, loco_slip_control).
"""

from __future__ import annotations

import functools
import importlib
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import deserialize_message
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from loco_core.errors import LocoError
from loco_ros import intra
from loco_bag.cdr import from_cdr
from loco_ros.qos import LATEST, topic_qos

EXIT_FATAL = 1
"""Exit code of a node that stopped on a fatal error (bad parameter, missing file, lost graph)."""

GRAPH_LINE_PREFIX = "loco-graph: "
"""Nodes print one JSON line with this prefix on stdout when they finish (the orchestrator reads it)."""


@functools.cache
def rclpy_types(name: str) -> Any:
    """The rclpy class of a full type name ("sensor_msgs/msg/JointState"): the rclpy resolver for loco_core.messages."""
    package, kind, cls = name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), cls)


class NodeError(LocoError):
    """A fatal, user-facing problem of a node: printed as one line, exit code EXIT_FATAL."""


def publisher(node: Node, type_name: str, topic: str, *, lifecycle: bool = False):
    """A publisher with the topic's profile and no default QoS-event callbacks (through the process's bus);
    `lifecycle`: a LifecycleNode's, active with the node.

    Every endpoint of a topic uses the same profile, so an incompatible-QoS event cannot
    happen; leaving the event handlers out also avoids the EventsExecutor/QoS-event lock
    ordering issue of rmw_fastrtps (ros2/rmw_fastrtps#890).
    """
    create = node.create_lifecycle_publisher if lifecycle else node.create_publisher
    callbacks = PublisherEventCallbacks(use_default_callbacks=False)
    return local_publisher(node, create(rclpy_types(type_name), topic, topic_qos(topic), event_callbacks=callbacks))


def local_publisher(node: Node, dds_publisher):
    """`dds_publisher` behind the process's bus (loco_ros.intra), or as it is when the process has none."""
    bus = intra.bus_of(node)
    if bus is None:
        return dds_publisher
    qos = dds_publisher.qos_profile
    latched = qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
    return intra.LocalPublisher(bus, dds_publisher, qos.depth if latched else None)


def fail(node: Node, message: str) -> None:
    """Stop the node on a fatal error from inside a callback: main() prints `message` as one line, exit 1.

    (Raising out of a callback would work too, but the EventsExecutor prints a traceback first.)
    """
    if getattr(node, "fatal_error", None) is None:
        node.fatal_error = message
    node.context.try_shutdown()


def guarded(node: Node, callback: Callable[..., None]) -> Callable[..., None]:
    """`callback` with user errors (LocoError) turned into fail(node, ...)."""

    def run(*args: Any) -> None:
        try:
            callback(*args)
        except LocoError as error:
            fail(node, str(error))

    return run


def subscription(
    node: Node,
    type_name: str,
    topic: str,
    callback: Callable[[Any], None],
    *,
    raw: bool = False,
    qos: QoSProfile | None = None,
    background: bool = False,
):
    """A subscription with the topic's profile (or `qos`) and no default QoS-event callbacks (through the bus).

    `background`: with the process's bus (loco_ros.intra), its samples wait until the
    sensor-to-command path has none queued (the recorder's subscriptions).
    """
    msg_type, qos, on_message = rclpy_types(type_name), qos or topic_qos(topic), guarded(node, callback)

    def reader():
        return node.create_subscription(
            msg_type,
            topic,
            on_message,
            qos,
            raw=raw,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False),
        )

    bus = intra.bus_of(node)
    if bus is None:
        return reader()
    deliver = on_message if raw else (lambda data: on_message(deserialize_message(data, msg_type)))
    return intra.LocalSubscription(bus, node, node.resolve_topic_name(topic), deliver, qos.depth, background, reader)


def has_bus(node: Node) -> bool:
    """Whether the node's process has a bus (loco_ros.intra): in-process delivery and call_at."""
    return intra.bus_of(node) is not None


def call_at(node: Node, due_ns: int, fn: Callable[[], None]) -> None:
    """fn() at perf_counter_ns() == due_ns on the process's spinning thread, spin-waiting the last stretch.

    The process's bus (loco_ros.intra) does it: its DDS writes and recording go first, in the
    wait. Needs the bus (has_bus).
    """
    intra.bus_of(node).call_at(due_ns, fn)


def stream_subscription(node: Node, type_name: str, topic: str, callback: Callable[[Any], None]):
    """A subscription (QoS LATEST) whose callback gets the sample decoded from its CDR bytes by rosbags.

    For the per-sample inputs of the 1 kHz loop. The message has the rclpy class's field
    names (loco_core.messages reads both), and rosbags builds it faster than rclpy's typed
    take (docs/benchmarks.md). A
    payload that does not decode is dropped like a lost sample, with a warning and a count
    in `node.undecodable`.
    """

    def on_raw(data: bytes | None) -> None:
        if data is None:  # a sample replaced by a newer one before it was taken (LATEST)
            return
        try:
            msg = _decoded(data, type_name)
        except Exception as error:  # a foreign publisher's malformed CDR: not ours to crash on
            count = getattr(node, "undecodable", 0) + 1
            node.undecodable = count
            if count == 1 or count % 1000 == 0:
                node.get_logger().warn(f"{topic}: dropped {count} undecodable sample(s): {error}")
            return
        callback(msg)

    return subscription(node, type_name, topic, on_raw, raw=True, qos=LATEST)


_last_decoded: dict[str, tuple[bytes, Any]] = {}


def _decoded(data: bytes, type_name: str) -> Any:
    """from_cdr, once per in-process sample: the subscriptions of a sample's type share its message.

    In-process delivery (loco_ros.intra) hands every local subscription the same bytes object,
    so the second one (motor_feedback: the estimator and the controller) reuses the first's
    message, as rclcpp's intra-process delivery shares one const message between its
    subscriptions: a callback must not modify the message it is given (none here does; its
    arrays are read-only views of the payload anyway).
    """
    last = _last_decoded.get(type_name)
    if last is not None and last[0] is data:
        return last[1]
    msg = from_cdr(data, type_name)
    _last_decoded[type_name] = (data, msg)
    return msg


# -------------------------------------------------------------- parameters
def declare(
    node: Node,
    name: str,
    default: Any,
    description: str,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    choices: Sequence[str] | None = None,
) -> Any:
    """Declare a read-only parameter with a descriptor (units in the description) and return its value.

    Ranges become FloatingPointRange/IntegerRange (rclpy rejects values outside with a
    message); `choices` are checked here. Any rejection is a NodeError naming the parameter.
    """
    descriptor = ParameterDescriptor(description=description, read_only=True)
    if minimum is not None or maximum is not None:
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            raise TypeError(f"{name}: a range needs a numeric default")
        if isinstance(default, int):
            descriptor.integer_range = [
                IntegerRange(
                    from_value=int(minimum if minimum is not None else -(2**62)),
                    to_value=int(maximum if maximum is not None else 2**62),
                    step=1,
                )
            ]
        else:
            descriptor.floating_point_range = [
                FloatingPointRange(
                    from_value=float(minimum if minimum is not None else -math.inf),
                    to_value=float(maximum if maximum is not None else math.inf),
                    step=0.0,
                )
            ]
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except rclpy.exceptions.ParameterException as error:
        raise NodeError(f"parameter {name}: {' '.join(str(error).split())} ({description})") from None
    if isinstance(default, float) and isinstance(value, int):
        value = float(value)
    if choices is not None and value not in choices:
        raise NodeError(f"parameter {name}: {value!r} is not one of {', '.join(choices)}")
    return value


def check_overrides(node: Node) -> None:
    """A NodeError for a parameter given to the node (--params-file, -p) that it has not declared.

    ROS 2 keeps such an override unused without a word, so a misspelt name would leave its
    default in force. QoS overrides (`qos_overrides.*`, read when a publisher is made) pass.
    """
    given = getattr(node, "_parameter_overrides", {})  # rclpy's store of the node's --ros-args overrides
    unknown = sorted(name for name in given if not node.has_parameter(name) and not name.startswith("qos_overrides."))
    if unknown:
        declared = ", ".join(sorted(node.get_parameters_by_prefix("")))
        raise NodeError(f"parameter {unknown[0]}: {node.get_name()} has no such parameter (its parameters: {declared})")


def existing_file(value: str, parameter: str) -> Path:
    path = Path(value)
    if not value:
        raise NodeError(f"parameter {parameter}: not set (expected a file path)")
    if not path.is_file():
        raise NodeError(f"parameter {parameter}: {value}: no such file")
    return path


# ------------------------------------------------------------------- main
def report_line(payload: dict[str, Any]) -> None:
    """The node's summary for the orchestrator: one JSON line on stdout."""
    print(GRAPH_LINE_PREFIX + json.dumps(payload, sort_keys=True), flush=True)


def fatal(node_name: str, message: str) -> None:
    print(f"{node_name}: error: {' '.join(message.split())}", file=sys.stderr, flush=True)


class Counter:
    """Counts what a node publishes per topic (lock-step check: published == recorded)."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}

    def wrap(self, pub, topic: str) -> Callable[[Any], None]:
        self.counts.setdefault(topic, 0)

        def publish(msg: Any) -> None:
            pub.publish(msg)
            self.counts[topic] += 1

        return publish


def wait_then(
    node: Node, ready: Callable[[], bool], then: Callable[[], None], timeout_s: float, what: str, period_s: float = 0.01
) -> None:
    """Poll `ready()` on a wall-clock timer; call `then()` once it holds, or fail with a NodeError."""
    from rclpy.clock import Clock, ClockType

    deadline = time.monotonic() + timeout_s
    state: dict[str, Any] = {}

    def poll() -> None:
        if ready():
            state["timer"].cancel()
            then()
        elif time.monotonic() > deadline:
            state["timer"].cancel()
            fail(node, f"timed out after {timeout_s:g} s waiting for {what}")

    state["timer"] = node.create_timer(period_s, guarded(node, poll), clock=Clock(clock_type=ClockType.STEADY_TIME))


# ------------------------------------------------------------- start-up
ParameterTable = Mapping[str, tuple[Any, str, Mapping[str, Any]]]
"""A node's parameters, ROS-free: name -> (default, description with units, range or choices for `declare`)."""


def declare_all(node: Node, table: ParameterTable) -> dict[str, Any]:
    """Declare every parameter of `table` (as `declare`); their values by name."""
    return {name: declare(node, name, default, text, **limits) for name, (default, text, limits) in table.items()}


def declare_startup(node: Node, outputs: str) -> tuple[str, int, float]:
    """The start-up parameters of a node that builds its cores from the scenario: (file, subscribers, timeout)."""
    scenario_file = declare(
        node, "scenario_file", "", "scenario file; empty = take the scenario text from the latched `scenario` topic"
    )
    wait_for = declare(
        node,
        "wait_for_subscribers",
        0,
        f"matched {outputs} subscribers required before subscribing to the inputs, count",
        minimum=0,
        maximum=100,
    )
    timeout = declare(
        node,
        "start_timeout_s",
        60.0,
        "give up waiting for the scenario or the subscribers after this long, s",
        minimum=0.1,
        maximum=3600.0,
    )
    return scenario_file, wait_for, timeout


def with_scenario(node: Node, scenario_file: str, timeout_s: float, configure: Callable[[Any], None]) -> None:
    """Call `configure(scenario)` once: at once from `scenario_file`, else from the latched `scenario` topic.

    The estimator and controller build their cores from the scenario exactly as the offline
    loop does; against the sim (or a PCC bridge) the topic carries the scenario file's text.
    """
    from loco_core.params import read_text_file
    from loco_core.scenario import scenario_from_text

    if scenario_file:
        path = existing_file(scenario_file, "scenario_file")
        configure(scenario_from_text(read_text_file(path), str(path)))
        return
    state = {"configured": False}

    def on_scenario(msg: Any) -> None:
        if not state["configured"]:
            state["configured"] = True
            configure(scenario_from_text(msg.data, "scenario topic"))

    subscription(node, "std_msgs/msg/String", "scenario", on_scenario)
    wait_then(node, lambda: state["configured"], lambda: None, timeout_s, "the latched `scenario` topic")


def when_subscribed(
    node: Node, publishers: list[Any], count: int, then: Callable[[], None], timeout_s: float, what: str
) -> None:
    """Call `then()` once every publisher has `count` matched subscribers (or fail after `timeout_s`)."""
    wait_then(
        node,
        lambda: all(p.get_subscription_count() >= count for p in publishers),
        then,
        timeout_s,
        f"{count} {what} subscribers",
    )
