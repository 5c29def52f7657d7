"""``loco topic list|echo|hz``: a running graph's topics, as `ros2 topic` shows them (no ros2 CLI here).

The graph's ROS domain comes from `--run DIR` (DIR/logs/graph.json of a running `loco run`),
`--domain N`, or ROS_DOMAIN_ID. The reader is one rclpy node of its own (loco_launch.live), BEST_EFFORT
on the streams, so it never holds a lock-step graph back; latched topics (scenario, notch) are
read as they are offered, so their current value arrives at once. A composed graph (real time)
writes a topic to DDS only for readers outside its process: reading one of its per-period topics
from here costs its loop that write each period.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

from loco_cli.commands.paths import positive_count

NAME = "topic"
HELP = "a running graph's topics: list, echo (messages as YAML), hz (rate)"
DISCOVERY_S = 1.0
"""How long `list` waits for discovery before answering."""
SETTLE_S = 0.5
DISCOVERY_LIMIT_S = 5.0
"""`list` (and an unknown topic's error) answers once the discovered topics and their endpoint counts have
not changed for SETTLE_S (discovery is eventually consistent: a busy graph's endpoints can take more than
DISCOVERY_S to be announced), and at the latest DISCOVERY_LIMIT_S after DISCOVERY_S."""


def _graph_arguments(parser: argparse.ArgumentParser) -> None:
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--run", type=Path, metavar="DIR", help="the --out directory of a running `loco run`")
    where.add_argument("--domain", type=int, metavar="N", help="a ROS domain id (default: $ROS_DOMAIN_ID)")
    parser.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="give up when no publisher or message has come within S seconds (default 10)",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="topic_action", metavar="ACTION", required=True)
    listing = actions.add_parser(
        "list",
        help="the topics on the graph's domain, with types and publishers",
        description="The topics on the graph's domain, once its run has begun (at most "
        "--timeout), with their types, publishers and subscribers.",
    )
    _graph_arguments(listing)
    echo = actions.add_parser(
        "echo",
        help="print a topic's messages (YAML-like, `---` between them)",
        description="Print a topic's messages as `ros2 topic echo` does.",
    )
    echo.add_argument("topic", help="e.g. estimate, /torque_command, sim/status")
    count = echo.add_mutually_exclusive_group()
    count.add_argument("--once", action="store_true", help="print one message and exit")
    count.add_argument("-n", type=positive_count, metavar="N", help="print N messages and exit")
    _graph_arguments(echo)
    hz = actions.add_parser(
        "hz",
        help="a topic's rate: average, min/max period, std dev, over a window",
        description="The rate a topic arrives at, as `ros2 topic hz` prints it (once a second).",
    )
    hz.add_argument("topic", help="e.g. motor_feedback")
    hz.add_argument(
        "--window",
        type=positive_count,
        default=10_000,
        metavar="N",
        help="messages the statistics are taken over (default 10000)",
    )
    hz.add_argument("-n", type=positive_count, metavar="N", help="print N reports and exit (default: until Ctrl-C)")
    _graph_arguments(hz)


def _domain(args: argparse.Namespace) -> int:
    from loco_launch.live import LiveError, check_domain, run_domain

    if args.run is not None:
        return run_domain(args.run)
    if args.domain is not None:
        return check_domain(args.domain)
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        raise LiveError("which graph? give --run DIR (of a running `loco run`) or --domain N")
    try:
        return check_domain(int(text))
    except ValueError:
        raise LiveError(f"ROS_DOMAIN_ID={text!r}: not a domain id") from None


def run(args: argparse.Namespace) -> int:
    from loco_launch.live import LiveGraph

    domain = _domain(args)
    action = {"list": _list, "echo": _echo, "hz": _hz}[args.topic_action]
    with LiveGraph(domain, "loco_topic") as live:
        try:
            action(live, args)
        except KeyboardInterrupt:  # the usual way to end an echo or hz
            pass
    return 0


def _list(live, args: argparse.Namespace) -> None:
    """Once the run has begun (all its nodes up; at most --timeout), else what is there by then."""
    from loco_launch.live import LiveError, wait_until_running

    try:
        wait_until_running(live, args.timeout)
    except LiveError:
        pass
    live.spin_for(DISCOVERY_S)
    topics = _settled_topics(live)
    if not topics:
        raise LiveError(f"no topics on ROS domain {live.domain_id} (no graph running there?)")
    width = max(len(name) for name in topics)
    for name, (types, publishers, subscribers) in sorted(topics.items()):
        print(f"{name.ljust(width)}  {', '.join(types)}  ({publishers} publishers, {subscribers} subscribers)")


def _settled_topics(live) -> dict[str, tuple[list[str], int, int]]:
    """{topic: (types, publishers, subscribers)} once it stopped changing (SETTLE_S), or at DISCOVERY_LIMIT_S."""

    def snapshot():
        return {
            name: (types, live.node.count_publishers(name), live.node.count_subscribers(name))
            for name, types in _graph_topics(live).items()
        }

    now = time.monotonic()
    give_up, last, since = now + DISCOVERY_LIMIT_S, snapshot(), now
    while now < give_up and now - since < SETTLE_S:
        live.spin_for(0.1)
        current, now = snapshot(), time.monotonic()
        if current != last:
            last, since = current, now
    return last


def _graph_topics(live) -> dict[str, list[str]]:
    """The domain's topics less ROS's own (rosout, parameter events)."""
    return {name: types for name, types in live.topic_types().items() if name not in ("/rosout", "/parameter_events")}


def _resolve(live, topic: str, timeout_s: float, run_dir: Path | None) -> tuple[str, str]:
    """(absolute name, type) of a topic with a publisher; LiveError when none comes within the timeout, or
    at once for a name that is none of loco's topics and not on the graph once its run has begun."""
    from loco_launch.live import LiveError, RunBegun
    from loco_core.topics import BY_NAME

    name = topic if topic.startswith("/") else "/" + topic
    known = BY_NAME.get(name.lstrip("/")) or BY_NAME.get(name)
    deadline = time.monotonic() + timeout_s
    with RunBegun(live) as run:
        while True:
            types = live.topic_types().get(name)
            if types and live.node.count_publishers(name):
                return name, known.type if known is not None and known.type in types else types[0]
            if known is None and run.begun and name not in (topics := _settled_topics(live)):
                raise _unknown_topic(live, topic, topics, begun=True)
            if time.monotonic() >= deadline:
                break
            live.spin_for(0.1)
            _check_run(run_dir)
        begun = run.begun
    if known is None and not types:
        raise _unknown_topic(live, topic, _settled_topics(live), begun)
    raise LiveError(
        f"no publisher of {name} on ROS domain {live.domain_id} within {timeout_s:g} s (is the graph running? "
        f"`loco topic list --domain {live.domain_id}`)"
    )


def _unknown_topic(live, topic: str, topics: dict[str, tuple[list[str], int, int]], begun: bool):
    from loco_launch.live import LiveError

    published = ", ".join(sorted(name for name, (_, publishers, _) in topics.items() if publishers)) or "none"
    state = "" if begun else "; its graph has not begun its run"
    return LiveError(f"unknown topic {topic} on ROS domain {live.domain_id} (topics there: {published}{state})")


def _check_run(run_dir: Path | None) -> None:
    """A LiveError once the `loco run` of --run DIR has finished."""
    if run_dir is not None:
        from loco_launch.live import run_domain

        run_domain(run_dir)


def _ready(live, args: argparse.Namespace) -> tuple[str, str]:
    """The topic's (name, type), once it may be read (loco_launch.live.GATED)."""
    from loco_launch.live import GATED, wait_until_running

    name, type_name = _resolve(live, args.topic, args.timeout, args.run)
    if name in GATED:
        wait_until_running(live, args.timeout)
    return name, type_name


class _Watch:
    """What ends a reader besides its count: no first message within --timeout, or (--run DIR) the run's end,
    looked at once a second."""

    def __init__(self, name: str, args: argparse.Namespace):
        self.name, self.timeout_s, self.run_dir = name, args.timeout, args.run
        self.started = self.checked = time.monotonic()
        self.any = False

    def __call__(self, arrived: bool) -> None:
        from loco_launch.live import LiveError

        now = time.monotonic()
        self.any = self.any or arrived
        if not self.any and now - self.started > self.timeout_s:
            raise LiveError(f"no message on {self.name} within {self.timeout_s:g} s")
        if now - self.checked >= 1.0:
            self.checked = now
            _check_run(self.run_dir)


def _echo(live, args: argparse.Namespace) -> None:
    """Every message (until -n or --once), waiting as long as the graph runs."""
    from loco_launch.live import decode, reader_qos

    name, type_name = _ready(live, args)
    wanted = 1 if args.once else args.n
    received: list[bytes] = []
    live.subscribe(name, type_name, received.append, qos=reader_qos(name, 100))
    watch, printed = _Watch(name, args), 0
    while wanted is None or printed < wanted:
        live.spin_for(0.05)
        for data in received[: None if wanted is None else wanted - printed]:
            print(yaml_text(decode(data, type_name)) + "\n---", flush=True)
            printed += 1
        watch(bool(received))
        received.clear()


def _hz(live, args: argparse.Namespace) -> None:
    """Once a second, the statistics of the last --window periods between arrivals (their receive stamps)."""
    import numpy as np

    from loco_launch.live import reader_qos

    name, type_name = _ready(live, args)
    stamps: list[int] = []

    def on_message(_data, info) -> None:
        stamps.append(info["received_timestamp"])

    live.subscribe(name, type_name, on_message, qos=reader_qos(name, 1000))
    watch, reports, last_report, counted = _Watch(name, args), 0, time.monotonic(), 0
    while args.n is None or reports < args.n:
        before = len(stamps)
        live.spin_for(0.02)
        watch(len(stamps) > before)
        if time.monotonic() - last_report < 1.0:
            continue
        last_report = time.monotonic()
        del stamps[: -args.window - 1]
        if len(stamps) < 2:  # as `ros2 topic hz`: nothing until there is a rate
            continue
        if stamps[-1] == counted:
            print("no new messages", flush=True)
            continue
        counted = stamps[-1]
        print(hz_text(np.diff(np.array(stamps, dtype=np.int64)) * 1e-9), flush=True)
        reports += 1


def hz_text(periods_s) -> str:
    """`ros2 topic hz`'s two lines from the periods between arrivals (s)."""
    import numpy as np

    periods = np.asarray(periods_s, dtype=float)
    mean = float(periods.mean())
    rate = 1.0 / mean if mean > 0 else math.inf
    return (
        f"average rate: {rate:.3f} Hz\n\tmin: {periods.min():.6f} s max: {periods.max():.6f} s "
        f"std dev: {periods.std():.6f} s window: {periods.size + 1}"
    )


def yaml_text(msg) -> str:
    """A message (rosbags' classes) as YAML, field by field, the way `ros2 topic echo` prints it."""
    return "\n".join(_yaml_lines(msg))


def _yaml_lines(msg) -> list[str]:
    import dataclasses

    import numpy as np

    lines = []
    # ROS field names are lower case; the type's constants (upper case) and __msgtype__ are not fields
    for field in (f.name for f in dataclasses.fields(msg) if not f.name.isupper() and not f.name.startswith("__")):
        value = getattr(msg, field)
        if hasattr(value, "__dataclass_fields__"):
            lines.append(f"{field}:")
            lines += ["  " + line for line in _yaml_lines(value)]
        elif isinstance(value, (list, tuple)) and value and hasattr(value[0], "__dataclass_fields__"):
            lines.append(f"{field}:")
            for item in value:
                body = _yaml_lines(item)
                lines += ["- " + body[0]] + ["  " + line for line in body[1:]]
        else:
            if isinstance(value, np.ndarray):
                value = value.tolist()
            lines.append(f"{field}: {_scalar(value)}")
    return lines


def _scalar(value) -> str:
    import yaml

    if isinstance(value, str):
        try:
            plain = yaml.safe_load(value) == value and ": " not in value and "\n" not in value
        except yaml.YAMLError:
            plain = False
        return value if plain and value else "'" + value.replace("'", "''") + "'"
    if isinstance(value, bytes):  # `byte` fields (a DiagnosticStatus level)
        return str(value[0]) if len(value) == 1 else "[" + ", ".join(str(b) for b in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_scalar(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    return str(value)
