"""One process of the graph: the executor, the spin loop and the Jazzy main() for one node or several.

return process.main(NODE_NAME, SimNode)         # a node's own process
process.run_nodes([(name, cls, ros_args), ...])  # a container (loco_ros.container)
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from loco_core.errors import LocoError
from loco_core.realtime import precise_timeouts
from loco_ros import intra
from loco_ros.node_helpers import EXIT_FATAL, NodeError, check_overrides, fatal, report_line


SPIN_BATCH = 50


def spin(executor, context, bus: intra.Bus | None = None) -> None:
    """Spin until the context shuts down (a signal or rclpy.shutdown); with `bus`, its in-process work first.

    A spin_once loop, not executor.spin(): rclpy 7.1.6's EventsExecutor.spin() never
    dispatches for these nodes (timers and subscriptions stay silent, a core busy), whereas its
    spin_once() does. The context is
    checked every SPIN_BATCH events (spin_once itself raises ExternalShutdownException once it
    is shut down; a check per event is a measurable share of the 1 kHz loop). The bus
    (loco_ros.intra) says how long spin_once may block: 0 while it has work (a poll), until its
    next timed call, or IDLE_TIMEOUT_S.
    """
    if bus is None:
        while context.ok():
            for _ in range(SPIN_BATCH):
                executor.spin_once(timeout_sec=0.1)
        return
    bus.bind(executor)
    while context.ok() and not bus.stop_requested:
        for _ in range(SPIN_BATCH):
            executor.spin_once(timeout_sec=bus.run())
            if bus.stop_requested:
                break


def stop_between_callbacks(bus: intra.Bus) -> None:
    """SIGINT and SIGTERM stop the loop between two pieces of work (instead of rclpy's handlers).

    rclpy's own handler raises KeyboardInterrupt wherever the main thread is: a sample taken off
    a local queue and not yet written by the composed recorder would be lost. Here the signal
    only asks the loop (loco_ros.process.spin) to stop; the nodes then finish as after any stop.
    """
    import signal

    def request_stop(signum, frame) -> None:
        bus.stop_requested = True

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)


def make_executor(context=None):
    """rclpy's EventsExecutor, every process's: 1.7 x the SingleThreadedExecutor's lock-step rate with one
    process per node (`loco bench graph`, docs/benchmarks.md), the only executor offered."""
    from rclpy.experimental import EventsExecutor

    return EventsExecutor(context=context)


ROS_ARGS_ERRORS = (rclpy._rclpy_pybind11.RCLError, rclpy._rclpy_pybind11.UnknownROSArgsError)
"""What rcl raises for malformed --ros-args (bad -p/-r rule, unknown flag, unreadable params file)."""


def main(node_name: str, factory: Callable[..., Node], argv: Sequence[str] | None = None) -> int:
    """The Jazzy main() pattern for one node per process (its --ros-args are the process's)."""
    return run_nodes([(node_name, factory, None)], argv)


def run_nodes(
    components: Sequence[tuple[str, Callable[..., Node], Sequence[str] | None]], argv: Sequence[str] | None = None
) -> int:
    """Create the nodes, spin them in one executor until shutdown; the process's exit code.

    `components`: (node name, factory, cli_args). cli_args None = the node takes the process's
    --ros-args (one node per process); a list = the node's own `--ros-args ...` (a container
    of several nodes, loco_ros.container), parsed for that node alone.

    The Jazzy pattern: init; spin; KeyboardInterrupt/ExternalShutdownException; destroy;
    try_shutdown. SIGINT and SIGTERM stop the spin loop between two callbacks
    (stop_between_callbacks); the nodes then finish and are destroyed cleanly (exit 0). A
    NodeError/LocoError (bad parameter, missing file) or an rcl error while parsing --ros-args
    prints one line `<node>: error: <reason>` and exits 1. A node may define `start()` (called
    once the executor has it) and `finish()` (called before destruction, to print its summary).
    """
    argv = list(sys.argv if argv is None else argv)
    own_args = len(components) == 1 and components[0][2] is None
    current = components[0][0]
    try:
        check_params_files(argv)
        precise_timeouts()
        rclpy.init(args=argv if own_args else argv[:1], signal_handler_options=SignalHandlerOptions.NO)
        bus = intra.install(rclpy.get_default_context())
        stop_between_callbacks(bus)
    except NodeError as error:
        fatal(current, str(error))
        return EXIT_FATAL
    except Exception as error:  # rcl's argument / params-file parser
        fatal(current, rcl_message(error, argv))
        return EXIT_FATAL
    nodes: list[Node] = []
    code = 0
    executor = None
    try:
        for current, factory, cli_args in components:  # noqa: B007 (`current` names the failing node below)
            try:
                nodes.append(
                    factory() if cli_args is None else factory(cli_args=list(cli_args), use_global_arguments=False)
                )
            except ROS_ARGS_ERRORS as error:
                raise NodeError(rcl_message(error, cli_args or argv)) from None
            check_overrides(nodes[-1])
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        for current, node in zip((c[0] for c in components), nodes):  # noqa: B007 (as above)
            start = getattr(node, "start", None)
            if start is not None:
                start()
        cpu_started, wall_started = time.process_time(), time.monotonic()
        try:
            _spin_profiled(executor, nodes[0].context, bus, components)
        finally:
            report_cpu([c[0] for c in components], cpu_started, wall_started)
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
        finish_nodes(nodes, bus)
        if executor is not None:
            executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def report_cpu(node_names: Sequence[str], cpu_started: float, wall_started: float) -> None:
    """The orchestrator's line of this process's CPU time (all threads) since `cpu_started` (time.process_time)
    and the wall time since `wall_started` (time.monotonic): the spin's cost, for `loco bench`. Its "node" is the
    process's nodes joined by "+" (one name for a process of one node)."""
    report_line(
        {
            "node": "+".join(node_names),
            "event": "cpu",
            "nodes": list(node_names),
            "cpu_s": time.process_time() - cpu_started,
            "spin_wall_s": time.monotonic() - wall_started,
        }
    )


ACK_WAIT_S = 1.0
"""At the end, how long the process waits for its reliable writers' last samples to be acknowledged."""


def finish_nodes(nodes: Sequence[Node], bus: intra.Bus) -> None:
    """Each node's `finish()`, the last one first, then what it published is delivered and acknowledged.

    Last first: a container lists the recorder first and the PCC side last (the orchestrator's order), so the
    PCC side answers the PCC at once and its final samples and /diagnostics still reach the recorder
    in the process, which closes the bag last. Then every reliable writer's samples are awaited
    (ACK_WAIT_S at most), so that a recorder in another process has them before this one exits.
    """
    bus.finish_queued()
    for node in reversed(nodes):
        finish = getattr(node, "finish", None)
        if finish is not None:
            try:
                finish()
            except Exception as error:  # a summary must not hide the exit status
                fatal(node.get_name(), f"while finishing: {error}")
        bus.finish_queued()
    wait_for_acknowledgements(nodes, ACK_WAIT_S)


def wait_for_acknowledgements(nodes: Sequence[Node], timeout_s: float) -> None:
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    for node in nodes:
        for publisher in node.publishers:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            try:
                publisher.wait_for_all_acked(Duration(nanoseconds=int(remaining * 1e9)))
            except Exception:  # the context is already shut down (a node's fatal error)
                return


def _spin_profiled(executor, context, bus, components) -> None:
    """spin(); with LOCO_PROFILE_DIR set (developer aid), under cProfile, one file per process."""
    profile_dir = os.environ.get("LOCO_PROFILE_DIR")
    if not profile_dir:
        spin(executor, context, bus)
        return
    import cProfile

    profiler = cProfile.Profile()
    try:
        profiler.runcall(spin, executor, context, bus)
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


def rcl_message(error: Exception, argv: Sequence[str]) -> str:
    text = " ".join(str(error).split())
    for i, arg in enumerate(argv):
        if arg == "--params-file" and i + 1 < len(argv) and not Path(argv[i + 1]).is_file():
            return f"--params-file {argv[i + 1]}: no such file"
    # rcl's messages end with ", at ./src/rcl/arguments.c:..." — keep the reason only
    return text.split(", at ")[0]
