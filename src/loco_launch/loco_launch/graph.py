"""Plain-Python orchestration of the node graph (no launch): sim, estimator, controller, recorder.

Each node runs as its own process (`python -m <package>.node --ros-args --params-file
config/<node>.yaml ...`) on a ROS domain reserved for this run (domain_coordinator), with
discovery limited to localhost, so two runs at once do not see each other. Start-up
order: recorder, controller, estimator, sim; every node waits until its outputs have
matched their subscribers before it subscribes to its inputs, and the sim waits for the
motor_feedback subscribers of all three before it publishes period 0 — so in lock-step
no message can be published before its readers exist.

The sim writes the ground truth to DIR/truth at the end of the run (its `truth_bag`
parameter, loco_sim.truth_log) rather than publishing it at the PCC rate; `loco report` reads
it beside the bag, as it does the PCC emulator's.

With `compose`, the sim, estimator and controller run as components of one process
(loco_ros.container: the same nodes, topics and parameters, intra-process delivery) and
the recorder apart: a sample then crosses no process boundary on its way round the loop
(docs/interfaces.md, "Process layouts"; figures in docs/benchmarks.md).

With `pcc` (HIL, docs/pcc-link.md) the PCC bridge node (loco_pcc_bridge) takes the sim's
place, facing either the PCC emulator (`emulator`: `python -m loco_sim.pcc_emulator`, a
process without ROS, started once the bridge reports the graph connected, writing
DIR/truth and DIR/pcc_emulator.json) or a real PCC (`udp://HOST:PORT`: no emulator, no
ground truth; the run lasts the scenario's duration from the connection). Always real time,
estimator `sync: latest`, every node on the system clock (`use_sim_time: false`, no
/clock). Ports on 127.0.0.1 for the emulator are picked free for each run.

Stopping: when the sim reports it has finished (a JSON line on its stdout), the recorder
gets SIGINT first (it drains and closes the bag while the publishers are still alive), then
the nodes. In HIL (the emulator has exited, the run's time is up, or Ctrl-C) the bridge goes
first instead: it answers the PCC's newest frame with zero torque at once and publishes its
last frame and /diagnostics, which the recorder, stopped next, still records. Each process is
sent SIGINT, then SIGTERM, then SIGKILL after timeouts. Logs go to DIR/logs/<node>.{out,err}.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from loco_core.errors import LocoError
from loco_sim.truth_log import TRUTH_BAG

ROOT = Path(__file__).resolve().parents[3]
CONFIG_DIR = ROOT / "config"
GRAPH_LINE_PREFIX = "loco-graph: "
CONTAINER = "loco_container"
PCC_SIDE = "pcc side"
"""The node that stands in for the PCC in a composition: loco_sim (SIL) or loco_pcc_bridge (HIL)."""
RECORDER = "loco_recorder"
COMPOSITIONS = {
    "none": (),  # one process per node
    "all": ("loco_slip_control", "loco_estimator", PCC_SIDE),
    "all+recorder": (RECORDER, "loco_slip_control", "loco_estimator", PCC_SIDE),  # one process for the graph
}
REALTIME_COMPOSE = "all+recorder"
"""The layout of `--mode realtime` without --compose: the whole graph in one process (sim or bridge,
estimator, controller, recorder). Each sample goes round the loop by in-process delivery
(loco_ros.intra): no DDS write, no process wake-up; the recording is done in the loop's slack.
With the recorder in a process of its own (`all`), every sample is also a DDS write to it from the
loop's thread, and on a 2-core machine the second busy process competes with the loop: `all`
missed more deadlines than all+recorder, by far more when the machine was busy
(docs/benchmarks.md, `loco bench realtime`)."""
BRIDGE = "loco_pcc_bridge"
EMULATOR = "loco_pcc_emulator"
EMULATOR_SUMMARY = "pcc_emulator.json"
STOP_ORDER = ("loco_recorder", "loco_slip_control", "loco_estimator", CONTAINER, "loco_sim", BRIDGE, EMULATOR)
HIL_STOP_ORDER = (BRIDGE, CONTAINER, "loco_recorder", "loco_slip_control", "loco_estimator", EMULATOR)
"""HIL: the bridge (or the container that holds it) first, so it answers the PCC at once, and the recorder
after it, so the bag holds the bridge's last frames, commands and /diagnostics."""
EMULATOR_OPTIONS = {
    "fallback_periods": "--fallback-periods",
    "fallback_ramp_s": "--fallback-ramp-s",
    "fault": "--fault",
    "fault_start_s": "--fault-start-s",
    "fault_end_s": "--fault-end-s",
}
"""sim_params the emulator takes too (as its command-line options): the PCC policy and the fault switch."""
SIGINT_TIMEOUT_S = 10.0
SIGTERM_TIMEOUT_S = 5.0
MODES = ("lockstep", "realtime")


class GraphError(LocoError):
    """A node of the graph failed or the graph did not connect/finish in time."""


@dataclass
class NodeProcess:
    name: str
    argv: list[str]
    log_dir: Path
    process: subprocess.Popen | None = None
    returncode: int | None = None
    stopped_by_us: bool = False

    @property
    def out_path(self) -> Path:
        return self.log_dir / f"{self.name}.out"

    @property
    def err_path(self) -> Path:
        return self.log_dir / f"{self.name}.err"

    def start(self, env: dict[str, str]) -> None:
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            self.process = subprocess.Popen(
                self.argv, stdout=out, stderr=err, env=env, cwd=ROOT, start_new_session=True
            )

    def poll(self) -> int | None:
        if self.process is not None and self.returncode is None:
            self.returncode = self.process.poll()
        return self.returncode

    def summary_lines(self) -> list[dict[str, Any]]:
        lines = []
        if self.out_path.exists():
            for line in self.out_path.read_text(errors="replace").splitlines():
                if line.startswith(GRAPH_LINE_PREFIX):
                    try:
                        lines.append(json.loads(line[len(GRAPH_LINE_PREFIX) :]))
                    except json.JSONDecodeError:
                        pass
        return lines

    def last_stderr_line(self) -> str:
        if not self.err_path.exists():
            return ""
        lines = [ln.strip() for ln in self.err_path.read_text(errors="replace").splitlines() if ln.strip()]
        errors = [ln for ln in lines if ": error: " in ln]  # `<node>: error: <reason>` (loco_ros.node_helpers.fatal)
        return (errors or lines or [""])[-1]

    def stop(self) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
        if self.process is None or self.poll() is not None:
            return self.returncode
        self.stopped_by_us = True
        for sig, timeout in (
            (signal.SIGINT, SIGINT_TIMEOUT_S),
            (signal.SIGTERM, SIGTERM_TIMEOUT_S),
            (signal.SIGKILL, SIGTERM_TIMEOUT_S),
        ):
            try:
                self.process.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                self.returncode = self.process.wait(timeout)
                break
            except subprocess.TimeoutExpired:
                continue
        return self.poll()


@dataclass
class GraphConfig:
    scenario: Path | None
    out: Path
    mode: str = "lockstep"
    replay: Path | None = None
    sim_params: dict[str, Any] = field(default_factory=dict)
    estimator_params: dict[str, Any] = field(default_factory=dict)
    controller_params: dict[str, Any] = field(default_factory=dict)
    record: bool = True
    compose: str = "none"
    """Which nodes share one process (loco_ros.container), COMPOSITIONS."""
    pcc: str = "none"
    """What stands in for the PCC: none (the sim node), emulator, or udp://HOST:PORT (a real PCC)."""
    bridge_params: dict[str, Any] = field(default_factory=dict)

    @property
    def hil(self) -> bool:
        return self.pcc != "none"


def pcc_endpoint(pcc: str) -> tuple[str, int]:
    """(host, port) of `--pcc udp://HOST:PORT`; GraphError naming what is wrong."""
    from loco_trdp.udp import Endpoint, LinkError

    if not pcc.startswith("udp://"):
        raise GraphError(f"--pcc {pcc}: expected none, emulator or udp://HOST:PORT")
    try:
        endpoint = Endpoint.parse(pcc, "--pcc")
    except LinkError as error:
        raise GraphError(str(error)) from None
    return endpoint.host, endpoint.port


def free_udp_ports(count: int, host: str = "127.0.0.1") -> list[int]:
    """`count` different UDP ports nobody has bound on `host` right now (the kernel's picks, all bound at once)."""
    probes = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(count)]
    try:
        for probe in probes:
            probe.bind((host, 0))
        return [probe.getsockname()[1] for probe in probes]
    finally:
        for probe in probes:
            probe.close()


def _param_args(params: dict[str, Any]) -> list[str]:
    args = []
    for key, value in params.items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        args += ["-p", f"{key}:={value}"]
    return args


class Graph:
    """The processes of one run; use as a context manager (always stops everything)."""

    def __init__(self, config: GraphConfig):
        self.config = config
        self.log_dir = config.out / "logs"
        self.bag = config.out / "bag"
        self.nodes: dict[str, NodeProcess] = {}
        self.domain_id: int | None = None
        self._stack = ExitStack()

    # ------------------------------------------------------------ commands
    def _argv(self) -> dict[str, list[str]]:
        c = self.config
        py = sys.executable
        sync = "stamp" if c.mode == "lockstep" and not c.hil else "latest"
        sim_time = {"use_sim_time": False} if c.hil else {}  # against a PCC there is no /clock
        est = {"sync": sync, "wait_for_subscribers": 2 if c.record else 1, **sim_time, **c.estimator_params}
        ctl = {"wait_for_subscribers": 2 if c.record else 1, **sim_time, **c.controller_params}
        nodes = {
            "loco_slip_control": (
                "loco_slip_control.node",
                "ControllerNode",
                ["--params-file", str(CONFIG_DIR / "loco_slip_control.yaml"), *_param_args(ctl)],
            )
        }
        if self.estimating:
            nodes["loco_estimator"] = (
                "loco_estimator.node",
                "EstimatorNode",
                ["--params-file", str(CONFIG_DIR / "loco_estimator.yaml"), *_param_args(est)],
            )
        if c.hil:
            nodes[BRIDGE] = (
                "loco_pcc_bridge.node",
                "BridgeNode",
                ["--params-file", str(CONFIG_DIR / "loco_pcc_bridge.yaml"), *_param_args(self._bridge_params())],
            )
        else:
            sim = {"timing_mode": c.mode, "wait_for_subscribers": self._feedback_readers()}
            if c.replay is not None:
                sim["replay_bag"] = str(c.replay.resolve())
            elif c.scenario is not None:
                sim["scenario"] = str(c.scenario.resolve())
                sim["truth_bag"] = str((c.out / TRUTH_BAG).resolve())  # off the DDS path (loco_sim.truth_log)
            sim.update(c.sim_params)
            nodes["loco_sim"] = (
                "loco_sim.node",
                "SimNode",
                ["--params-file", str(CONFIG_DIR / "loco_sim.yaml"), *_param_args(sim)],
            )
        argv: dict[str, list[str]] = {}
        recorder_args = ["-p", f"use_sim_time:={'false' if c.hil else 'true'}"]
        if c.record:
            nodes[RECORDER] = ("loco_ros.recorder", "RecorderNode", ["-p", f"out:={self.bag}", *recorder_args])
        pcc_side = BRIDGE if c.hil else "loco_sim"
        composed = [
            pcc_side if name == PCC_SIDE else name
            for name in COMPOSITIONS[c.compose]
            if name in nodes or name == PCC_SIDE
        ]
        if c.record and RECORDER not in composed:  # first: it subscribes before anything is published
            argv[RECORDER] = [py, "-m", "loco_ros.recorder", "--out", str(self.bag), "--ros-args", *recorder_args]
        if composed:
            container = [py, "-m", "loco_ros.container"]
            for name in composed:
                module, cls, ros_args = nodes[name]
                container += [f"{module}:{cls}", "--ros-args", *ros_args, "--"]
            argv[CONTAINER] = container
        for name, (module, _, ros_args) in nodes.items():
            if name not in composed and name not in argv:
                argv[name] = [py, "-m", module, "--ros-args", *ros_args]
        return argv

    @cached_property
    def estimating(self) -> bool:
        """Whether the graph has an estimator node: not for a scenario (or an estimator_kind) of `none`, e.g. the
        seed's open loop of Section 3.8; the controller then steps on each motor frame alone, as offline."""
        kind = self.config.estimator_params.get("estimator_kind", "scenario")
        if kind != "scenario":
            return bool(kind != "none")
        scenario = self._scenario()
        return scenario is None or scenario.estimator["kind"] != "none"

    def _scenario(self) -> Any:
        """The run's scenario (from its file, or the replayed bag's), None when neither can be read here: the
        nodes then report the problem themselves."""
        from loco_core.scenario import load_scenario, scenario_from_text

        c = self.config
        try:
            if c.replay is not None:
                from loco_bag.bag import read_bag

                return scenario_from_text(read_bag(c.replay, ("scenario",)).scenario_text, f"{c.replay} (scenario)")
            return load_scenario(c.scenario) if c.scenario is not None else None
        except LocoError:
            return None

    def _feedback_readers(self) -> int:
        """Subscribers the PCC side waits for on motor_feedback: the controller, the estimator, the recorder."""
        return 1 + int(self.estimating) + int(self.config.record)

    def _bridge_params(self) -> dict[str, Any]:
        c = self.config
        params: dict[str, Any] = {
            "autostart": True,
            "wait_for_subscribers": self._feedback_readers(),
            "scenario_file": str(c.scenario.resolve()),
        }
        if c.pcc == "emulator":
            self.bridge_port, self.emulator_port = free_udp_ports(2)
            params.update(
                local_address="127.0.0.1",
                local_port=self.bridge_port,
                pcc_address="127.0.0.1",
                pcc_port=self.emulator_port,
                pcc_source_port=self.emulator_port,
            )
        else:
            params["pcc_address"], params["pcc_port"] = pcc_endpoint(c.pcc)
        return {**params, **c.bridge_params}

    def _emulator_options(self) -> list[str]:
        options = []
        for key, value in self.config.sim_params.items():
            if key not in EMULATOR_OPTIONS:
                raise GraphError(f"sim parameter {key}: the PCC emulator takes only {', '.join(EMULATOR_OPTIONS)}")
            options += [EMULATOR_OPTIONS[key], str(value)]
        return options

    def _emulator_argv(self) -> list[str]:
        c = self.config
        return [
            sys.executable,
            "-m",
            "loco_sim.pcc_emulator",
            str(c.scenario.resolve()),
            "--bridge",
            f"127.0.0.1:{self.bridge_port}",
            "--listen",
            f"127.0.0.1:{self.emulator_port}",
            "--out",
            str(c.out),
            *self._emulator_options(),
        ]

    def __enter__(self) -> "Graph":
        from domain_coordinator import domain_id

        c = self.config
        if c.hil and (c.scenario is None or c.replay is not None):
            raise GraphError("--pcc needs a SCENARIO file (the train/run configuration) and no --replay")
        if c.pcc == "emulator":
            self._emulator_options()  # bad options fail before any process starts
        elif c.hil:
            pcc_endpoint(c.pcc)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.domain_id = self._stack.enter_context(domain_id(selector=_PidSelector()))
        from loco_launch.live import write_graph_info

        write_graph_info(self.log_dir, self.domain_id)  # for `loco topic ... --run DIR`
        env = dict(os.environ)
        env.update(
            ROS_DOMAIN_ID=str(self.domain_id),
            ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
            RMW_IMPLEMENTATION=env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp"),
            PYTHONUNBUFFERED="1",
        )
        env.pop("ROS_LOCALHOST_ONLY", None)
        self.env = env
        self._stack.callback(self.stop)
        for name, argv in self._argv().items():
            node = NodeProcess(name, argv, self.log_dir)
            node.start(env)
            self.nodes[name] = node
        return self

    def start_emulator(self) -> NodeProcess:
        """Start the PCC emulator (once the bridge is connected: its period 0 then reaches every node)."""
        node = NodeProcess(EMULATOR, self._emulator_argv(), self.log_dir)
        node.start(self.env)
        self.nodes[EMULATOR] = node
        return node

    def __exit__(self, *exc) -> None:
        self._stack.close()

    # ------------------------------------------------------------ running
    def bridge_connected(self) -> dict[str, Any] | None:
        for line in self.summaries().get(BRIDGE, []):
            if line.get("event") == "connected":
                return line
        return None

    def wait_connected(self, timeout_s: float) -> dict[str, Any]:
        """HIL: wait until the bridge reports the graph connected; GraphError if a node dies first or on timeout."""
        return self._wait(self.bridge_connected, timeout_s, "the graph did not connect", ())

    def _wait(self, done, timeout_s: float, what: str, ignore: tuple[str, ...]) -> Any:
        deadline = time.monotonic() + timeout_s
        while True:
            result = done()
            if result is not None:
                return result
            dead = self.failed(ignore=ignore)
            if dead:
                raise GraphError(self.describe_failure(dead[0]))
            if time.monotonic() > deadline:
                raise GraphError(f"{what} within {timeout_s:.0f} s (logs: {self.log_dir})")
            time.sleep(0.05)

    def emulator_finished(self) -> dict[str, Any] | None:
        """The emulator's summary once it has exited (0); a GraphError if it failed."""
        node = self.nodes.get(EMULATOR)
        if node is None or node.poll() is None:
            return None
        if node.returncode != 0:
            raise GraphError(self.describe_failure(node))
        return json.loads((self.config.out / EMULATOR_SUMMARY).read_text())

    def sim_finished(self) -> dict[str, Any] | None:
        for line in self.summaries().get("loco_sim", []):
            if line.get("event") == "finished":
                return line
        return None

    def failed(self, *, ignore: tuple[str, ...] = ()) -> list[NodeProcess]:
        return [n for n in self.nodes.values() if n.name not in ignore and n.poll() is not None and not n.stopped_by_us]

    def wait_finished(self, timeout_s: float, *, ignore: tuple[str, ...] = ()) -> dict[str, Any]:
        """Wait until the sim reports the end of the run (HIL: the emulator has exited, or the scenario's
        duration has passed against a real PCC); GraphError if a node dies first or on timeout."""
        c = self.config
        if not c.hil:
            return self._wait(self.sim_finished, timeout_s, "the run did not finish", ignore)
        self.wait_connected(timeout_s)
        if c.pcc == "emulator":
            if EMULATOR not in self.nodes:
                self.start_emulator()
            return self._wait(self.emulator_finished, timeout_s, "the run did not finish", ignore + (EMULATOR,))
        from loco_core.scenario import load_scenario

        duration = load_scenario(c.scenario).duration_s
        start = time.monotonic()
        try:
            self._wait(
                lambda: True if time.monotonic() >= start + duration else None,
                duration + 1.0,
                "the run did not end",
                ignore,
            )
        except KeyboardInterrupt:  # Ctrl-C ends a run against a real PCC early; the bag is kept
            duration = time.monotonic() - start
        return {"pcc": c.pcc, "duration_s": duration}

    def describe_failure(self, node: NodeProcess) -> str:
        code = node.poll()
        line = node.last_stderr_line() or "(no stderr)"
        records = node.name == RECORDER or any(arg.startswith("loco_ros.recorder:") for arg in node.argv)
        hint = (
            f"; the bag up to the recorder's last flush: `loco bag reindex {self.bag}` (or `loco report`)"
            if records and self.bag.exists()
            else ""
        )
        return f"{node.name} exited with code {code}: {line}{hint}"

    def stop(self) -> dict[str, int | None]:
        """SIL: recorder first (it drains while the publishers live), then the nodes, sim last.
        HIL: the bridge first, then the recorder, then the rest (HIL_STOP_ORDER)."""
        codes = {}
        for name in HIL_STOP_ORDER if self.config.hil else STOP_ORDER:
            if name in self.nodes:
                codes[name] = self.nodes[name].stop()
        return codes

    def summaries(self) -> dict[str, list[dict[str, Any]]]:
        """Each node's summary lines by node name (a container prints the lines of all its nodes)."""
        lines: dict[str, list[dict[str, Any]]] = {}
        for process in self.nodes.values():
            for line in process.summary_lines():
                lines.setdefault(line.get("node", process.name), []).append(line)
        return lines


class _PidSelector:
    """domain_coordinator selector starting at a pid-dependent id (1..100): concurrent runs
    probe different ids first (the coordinator's port lock makes the final choice safe)."""

    def __init__(self) -> None:
        self._value = os.getpid() * 7

    def __call__(self) -> int:
        value = self._value % 100 + 1
        self._value += 1
        return value


def run_graph(config: GraphConfig, *, timeout_s: float | None = None, status: bool = False) -> dict[str, Any]:
    """Run the graph to the end of the scenario (or the replayed bag); returns the run summary.

    `status`: a live status line on stderr while it runs, when that is a terminal (loco_launch.live.GraphStatus).
    Raises GraphError naming the node that failed (and its last stderr line).
    """
    if timeout_s is None:
        timeout_s = _default_timeout(config)
    started = time.perf_counter()
    with Graph(config) as graph:
        line = _status_line(config, graph) if status else None
        try:
            finished = graph.wait_finished(timeout_s)
        finally:
            if line is not None:
                line.stop()
        codes = graph.stop()
        summaries = graph.summaries()
        bad = [n for n in graph.nodes.values() if codes.get(n.name) not in (0,)]
        if bad:
            raise GraphError(graph.describe_failure(bad[0]))
    return {
        "domain_id": graph.domain_id,
        "compose": config.compose,
        "pcc": config.pcc,
        "wall_s": time.perf_counter() - started,
        "sim": finished,
        "nodes": summaries,
        "exit_codes": codes,
    }


def _status_line(config: GraphConfig, graph: Graph):
    from loco_launch.live import GraphStatus

    label, duration = "replay", None
    if config.scenario is not None and config.replay is None:
        from loco_core.scenario import load_scenario

        scenario = load_scenario(config.scenario)
        label, duration = scenario.name, scenario.duration_s
    line = GraphStatus(label, duration_s=duration, hil=config.hil, estimate=config.mode == "lockstep")
    line.start(graph.domain_id)
    return line


def _default_timeout(config: GraphConfig) -> float:
    periods = 20_000
    if config.scenario is not None and config.replay is None:
        from loco_core.scenario import load_scenario

        periods = load_scenario(config.scenario).periods
    return 60.0 + periods / 100.0  # start-up (core builds) + at least 100 periods/s (HIL: real time)
