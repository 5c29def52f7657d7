"""rclpy helpers shared by the graph's nodes: types, QoS by role, parameters, the Jazzy main().

Nothing here knows physics or control; the nodes convert messages, parameters and
timers into calls of the ROS-free cores (loco_sim, loco_estimator, loco_slip_control).
"""

from __future__ import annotations

import functools
import importlib
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from loco_core.errors import LocoError

EXIT_FATAL = 1
"""Exit code of a node that stopped on a fatal error (bad parameter, missing file, lost graph)."""

GRAPH_LINE_PREFIX = "loco-graph: "
"""Nodes print one JSON line with this prefix on stdout when they finish (the orchestrator reads it)."""


class NodeError(LocoError):
    """A fatal, user-facing problem of a node: printed as one line, exit code EXIT_FATAL."""


# ------------------------------------------------------------------ types
@functools.cache
def rclpy_types(name: str) -> Any:
    """The rclpy class of a full type name ("sensor_msgs/msg/JointState"): loco_core.messages' resolver."""
    package, kind, cls = name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), cls)


# -------------------------------------------------------------------- QoS
STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
"""Per-sample topics. RELIABLE: a reliable publisher matches every subscriber and no sample of the
1 kHz loop is lost between matched endpoints (lock-step and recordings depend on it). Depth 100 =
100 ms at 1 kHz: how long a subscriber (the recorder) may stall before a KEEP_LAST writer has to
drop what it has not acknowledged. VOLATILE: a late joiner gets no old samples as new ones."""

LATEST = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
"""The estimator's, controller's and sim's own inputs (stream_subscription): a consumer that falls
behind works on the newest sample instead of a backlog (in real time an overrun then costs the
periods it lasted, not a growing delay). Lock-step loses nothing: it has at most one sample per
topic in flight. RELIABLE matches the STREAM writers; the recorder keeps STREAM's depth 100."""

LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""State, not a stream (notch, scenario text): a node that starts later gets the current value at once."""

CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.VOLATILE)
"""/clock publisher: only the newest time matters; reliable so that it also matches reliable readers
(rclpy's own time source subscribes best-effort, depth 1, which a reliable writer serves)."""


def topic_qos(topic: str) -> QoSProfile:
    """The profile of a graph topic (docs/interfaces.md)."""
    if topic in ("notch", "scenario"):
        return LATCHED
    if topic == "/clock":
        return CLOCK
    return STREAM


def publisher(node: Node, type_name: str, topic: str):
    """A publisher with the topic's profile and no default QoS-event callbacks.

    Every endpoint of a topic uses the same profile, so an incompatible-QoS event cannot
    happen; leaving the event handlers out also avoids the EventsExecutor/QoS-event lock
    ordering issue of rmw_fastrtps (ros2/rmw_fastrtps#890).
    """
    return node.create_publisher(rclpy_types(type_name), topic, topic_qos(topic),
                                 event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))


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


def subscription(node: Node, type_name: str, topic: str, callback: Callable[[Any], None], *, raw: bool = False,
                 qos: QoSProfile | None = None):
    """A subscription with the topic's profile (or `qos`) and no default QoS-event callbacks."""
    return node.create_subscription(rclpy_types(type_name), topic, guarded(node, callback), qos or topic_qos(topic),
                                    raw=raw, event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))


@functools.cache
def _wire_typestore():
    from loco_cli.bagtypes import typestore

    return typestore()


def wire_types(name: str) -> Any:
    """The rosbags class of a full type name: loco_core.messages' resolver for what a node publishes as CDR."""
    return _wire_typestore().types[name]


def to_cdr(msg: Any) -> bytes:
    """A message built with wire_types as the CDR bytes rclpy publishes as is (publish of serialized data).

    Serialising with rosbags and publishing the bytes costs less than rclpy's conversion of
    the nested Python message to C and its serialisation; subscribers see the same CDR.
    """
    return bytes(_wire_typestore().serialize_cdr(msg, msg.__msgtype__))


def from_cdr(data: bytes, type_name: str) -> Any:
    """The wire_types message decoded from CDR bytes (rosbags; raises on a malformed payload)."""
    return _wire_typestore().deserialize_cdr(data, type_name)


def stream_subscription(node: Node, type_name: str, topic: str, callback: Callable[[Any], None]):
    """A subscription (QoS LATEST) whose callback gets the sample decoded from its CDR bytes by rosbags.

    For the per-sample inputs of the 1 kHz loop. The message has the rclpy class's field
    names (loco_core.messages reads both), and rosbags builds it 2-4x faster than rclpy's
    typed take (Imu 6 vs 20 us, TwistWithCovarianceStamped 5 vs 22 us, measured here). A
    payload that does not decode is dropped like a lost sample, with a warning and a count
    in `node.undecodable`.
    """
    def on_raw(data: bytes | None) -> None:
        if data is None:                # a sample replaced by a newer one before it was taken (LATEST)
            return
        try:
            msg = from_cdr(data, type_name)
        except Exception as error:     # a foreign publisher's malformed CDR: not ours to crash on
            count = getattr(node, "undecodable", 0) + 1
            node.undecodable = count
            if count == 1 or count % 1000 == 0:
                node.get_logger().warn(f"{topic}: dropped {count} undecodable sample(s): {error}")
            return
        callback(msg)

    return subscription(node, type_name, topic, on_raw, raw=True, qos=LATEST)


# -------------------------------------------------------------- parameters
def declare(node: Node, name: str, default: Any, description: str, *, minimum: float | None = None,
            maximum: float | None = None, choices: Sequence[str] | None = None) -> Any:
    """Declare a read-only parameter with a descriptor (units in the description) and return its value.

    Ranges become FloatingPointRange/IntegerRange (rclpy rejects values outside with a
    message); `choices` are checked here. Any rejection is a NodeError naming the parameter.
    """
    descriptor = ParameterDescriptor(description=description, read_only=True)
    if minimum is not None or maximum is not None:
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            raise TypeError(f"{name}: a range needs a numeric default")
        if isinstance(default, int):
            descriptor.integer_range = [IntegerRange(from_value=int(minimum if minimum is not None else -2**62),
                                                     to_value=int(maximum if maximum is not None else 2**62), step=1)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(minimum if minimum is not None else -math.inf),
                to_value=float(maximum if maximum is not None else math.inf), step=0.0)]
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except rclpy.exceptions.ParameterException as error:
        raise NodeError(f"parameter {name}: {' '.join(str(error).split())} ({description})") from None
    if isinstance(default, float) and isinstance(value, int):
        value = float(value)
    if choices is not None and value not in choices:
        raise NodeError(f"parameter {name}: {value!r} is not one of {', '.join(choices)}")
    return value


def existing_file(value: str, parameter: str) -> Path:
    path = Path(value)
    if not value:
        raise NodeError(f"parameter {parameter}: not set (expected a file path)")
    if not path.is_file():
        raise NodeError(f"parameter {parameter}: {value}: no such file")
    return path


def freeze_startup_heap() -> None:
    """gc.freeze() once a node is built, before its loop starts.

    Moves what start-up allocated (imports, cores, reference tables) out of the cyclic
    collector's reach, so the full collections that the loop's allocations trigger scan only
    the loop's own objects. Measured composed at 1 kHz real time: deadline misses 42 -> 32 %;
    at 500 Hz: p99 latency 2.37 -> 1.69 ms, misses 1.3 -> 0.7 %.
    """
    import gc

    gc.freeze()


# ---------------------------------------------------------------- executor
EXECUTORS = ("events", "single_threaded")
DEFAULT_EXECUTOR = "events"
"""EventsExecutor: measured ~1.7x the lock-step rate of the SingleThreadedExecutor here
(see loco_cli.benchmarks.graph and docs/interfaces.md "Timing modes")."""


SPIN_BATCH = 50


def spin(executor, context) -> None:
    """Spin until the context shuts down (a signal or rclpy.shutdown).

    A spin_once loop, not executor.spin(): rclpy 7.1.6's EventsExecutor.spin() never
    dispatches here (timers and subscriptions stay silent, a core busy), whereas its
    spin_once() does; the loop costs the same for the SingleThreadedExecutor. The context is
    checked every SPIN_BATCH events (spin_once itself raises ExternalShutdownException once it
    is shut down; the check per event was 2 % of the 1 kHz loop).
    """
    while context.ok():
        for _ in range(SPIN_BATCH):
            executor.spin_once(timeout_sec=0.1)


def make_executor(kind: str, context=None):
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


def executor_kind_from_args(argv: Sequence[str]) -> str:
    """`-p executor:=...` or the LOCO_EXECUTOR environment variable picks the executor (default events)."""
    import os

    kind = os.environ.get("LOCO_EXECUTOR", DEFAULT_EXECUTOR)
    for i, arg in enumerate(argv):
        if arg.startswith("executor:="):
            kind = arg.split(":=", 1)[1]
    if kind not in EXECUTORS:
        raise NodeError(f"executor: {kind!r} is not one of {', '.join(EXECUTORS)}")
    return kind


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


ROS_ARGS_ERRORS = (rclpy._rclpy_pybind11.RCLError, rclpy._rclpy_pybind11.UnknownROSArgsError)
"""What rcl raises for malformed --ros-args (bad -p/-r rule, unknown flag, unreadable params file)."""


def main(node_name: str, factory: Callable[..., Node], argv: Sequence[str] | None = None) -> int:
    """The Jazzy main() pattern for one node per process (its --ros-args are the process's)."""
    return run_nodes([(node_name, factory, None)], argv)


def run_nodes(components: Sequence[tuple[str, Callable[..., Node], Sequence[str] | None]],
              argv: Sequence[str] | None = None) -> int:
    """Create the nodes, spin them in one executor until shutdown; the process's exit code.

    `components`: (node name, factory, cli_args). cli_args None = the node takes the process's
    --ros-args (one node per process); a list = the node's own `--ros-args ...` (a container
    of several nodes, loco_cli.container), parsed for that node alone.

    The Jazzy pattern: init; spin; KeyboardInterrupt/ExternalShutdownException; destroy;
    try_shutdown. rclpy.init installs its SIGINT and SIGTERM handlers: either signal shuts
    the context down, spin raises ExternalShutdownException and the nodes are destroyed
    cleanly (exit 0). A NodeError/LocoError (bad parameter, missing file) or an rcl error
    while parsing --ros-args prints one line `<node>: error: <reason>` and exits 1. A node
    may define `start()` (called once the executor has it) and `finish()` (called before
    destruction, to print its summary).
    """
    argv = list(sys.argv if argv is None else argv)
    own_args = len(components) == 1 and components[0][2] is None
    current = components[0][0]
    try:
        kind = executor_kind_from_args(argv)
        check_params_files(argv)
        rclpy.init(args=argv if own_args else argv[:1])
    except NodeError as error:
        fatal(current, str(error))
        return EXIT_FATAL
    except Exception as error:   # rcl's argument / params-file parser
        fatal(current, _rcl_message(error, argv))
        return EXIT_FATAL
    nodes: list[Node] = []
    code = 0
    executor = None
    try:
        for current, factory, cli_args in components:
            try:
                nodes.append(factory() if cli_args is None
                             else factory(cli_args=list(cli_args), use_global_arguments=False))
            except ROS_ARGS_ERRORS as error:
                raise NodeError(_rcl_message(error, cli_args or argv)) from None
        executor = make_executor(kind)
        for node in nodes:
            executor.add_node(node)
        for current, node in zip((c[0] for c in components), nodes):
            start = getattr(node, "start", None)
            if start is not None:
                start()
        _spin_profiled(executor, nodes[0].context, components)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except LocoError as error:
        fatal(current, str(error))
        code = EXIT_FATAL
    finally:
        for node in nodes:
            if getattr(node, "fatal_error", None):
                fatal(node.get_name(), node.fatal_error)
                code = EXIT_FATAL
        for node in nodes:
            finish = getattr(node, "finish", None)
            if finish is not None:
                try:
                    finish()
                except Exception as error:   # a summary must not hide the exit status
                    fatal(node.get_name(), f"while finishing: {error}")
        if executor is not None:
            executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def _spin_profiled(executor, context, components) -> None:
    """spin(); with LOCO_PROFILE_DIR set (developer aid), under cProfile, one file per process."""
    profile_dir = os.environ.get("LOCO_PROFILE_DIR")
    if not profile_dir:
        spin(executor, context)
        return
    import cProfile

    profiler = cProfile.Profile()
    try:
        profiler.runcall(spin, executor, context)
    finally:
        profiler.dump_stats(os.path.join(profile_dir, "+".join(c[0] for c in components) + ".prof"))


def check_params_files(argv: Sequence[str]) -> None:
    """A missing --params-file as a NodeError (rcl would log its own ERROR line before failing)."""
    for i, arg in enumerate(argv):
        if arg == "--params-file":
            if i + 1 >= len(argv):
                raise NodeError("--params-file: expected a file after it")
            if not Path(argv[i + 1]).is_file():
                raise NodeError(f"--params-file {argv[i + 1]}: no such file")


def _rcl_message(error: Exception, argv: Sequence[str]) -> str:
    text = " ".join(str(error).split())
    for i, arg in enumerate(argv):
        if arg == "--params-file" and i + 1 < len(argv) and not Path(argv[i + 1]).is_file():
            return f"--params-file {argv[i + 1]}: no such file"
    # rcl's messages end with ", at ./src/rcl/arguments.c:..." — keep the reason only
    return text.split(", at ")[0]


def wait_then(node: Node, ready: Callable[[], bool], then: Callable[[], None], timeout_s: float,
              what: str, period_s: float = 0.01) -> None:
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
