"""The PCC emulator: the simulator and the PCC supervisor behind the TRDP-format telegrams; no ROS.

    python -m loco_sim.pcc_emulator SCENARIO --bridge HOST:PORT [--listen HOST:PORT] --out DIR

A plain process on its own clock at the scenario's PCC rate: the simulated PCC
(loco_sim.port.SimPort) on the sim node's loop (loco_pcc.PccLoop, real time); the emulator
carries its samples and commands as telegrams, sleeping in select() until SPIN_NS before a tick
and spin-polling from there. The clock starts once the link is up (loco_pcc.clock.LinkStart):
until then each frame goes out when the previous one's command is in, with no deadline, and
the first tick comes once ten in a row were answered within a period (or `--start-timeout-s`
after the first frame). Period
k-1 is closed with the commands that arrived by tick k (loco_sim.pcc: the newest valid,
on-time command applies; held torque, then the fallback ramp to zero after
`--fallback-periods` without one) — as soon as its command is in, else at the tick — the
simulator advances over it, and sample k's sensor frame (loco_trdp.datasets) goes to the
bridge on tick k, stamped with the simulation time and with the PCC flags of period k-1.
Commands are checked by loco_trdp's receiver (header, sequence) and must echo a sent
sample's sample_time and sample_index.

Writes DIR/truth (rosbag2 with `sim/ground_truth`, one per period, and the `scenario`; kept in
memory during the run and written at its end, loco_sim.truth_log), which `loco report` merges
with the graph's bag by sample stamp, and DIR/pcc_emulator.json
(the supervisor's counters, latency feedback sent -> command received, ticks, fallback
events). A lost tick (the process was late by more than a period) is skipped and counted,
as the sim node does: simulation time then lags the wall clock. Exits 0 at the end of the
scenario or on SIGINT/SIGTERM (the files are complete either way), 1 with one line
`loco_pcc_emulator: error: <reason>` on bad input.
"""

from __future__ import annotations

import argparse
import json
import select
import signal
import socket
import struct
import sys
import time
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Callable, NoReturn

from loco_core.errors import LocoError
from loco_core.realtime import freeze_startup_heap, precise_timeouts
from loco_core.scenario import Scenario, load_scenario
from loco_core.signals import FAULT_NONE, MODE_FALLBACK
from loco_pcc.clock import LINK_START_TIMEOUT_S
from loco_pcc.loop import PccLoop
from loco_sim.faults import FAULT_KINDS, SensorFault
from loco_sim.pcc import DEFAULT_FALLBACK_RAMP_S, DEFAULT_WATCHDOG_PERIODS, PccConfig, PccSupervisor, PeriodOutcome
from loco_sim.port import SimPlant, SimPort, SimSample
from loco_sim.truth_log import TRUTH_BAG, TruthLog
from loco_trdp.datasets import (
    PCC_COMMAND_MISSED,
    PCC_FALLBACK_ACTIVE,
    SENSOR_FRAME_COM_ID,
    TORQUE_COMMAND_COM_ID,
    TorqueCommandFrame,
    encode_sensor_frame,
    sensor_frame_from_measurements,
)
from loco_trdp.sequence import TelegramReceiver, TelegramSender
from loco_trdp.telegram import PD_UDP_PORT
from loco_trdp.udp import MAX_DATAGRAM, Endpoint, open_udp

NAME = "loco_pcc_emulator"
SPIN_NS = 200_000
"""Sleep in select() until this long before a tick, then spin: a sleeping thread's wake-up is late
by a machine-dependent amount (docs/benchmarks.md); the emulator owns its process, so it may spin."""
STOP_CHECK_S = 0.05
"""The longest select() between two looks at a stop request (SIGINT, SIGTERM)."""
SUMMARY_FILE = "pcc_emulator.json"
MAX_EVENTS = 100
"""Fallback events kept in the summary (the counters count them all)."""


SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
"""Linux: the kernel stamps each received datagram (CLOCK_REALTIME, struct timespec); the socket module
does not name the option."""
_TIMESPEC = struct.Struct("@qq")
_ANCILLARY_SPACE = socket.CMSG_SPACE(_TIMESPEC.size)


def _kernel_receive_stamps(sock: socket.socket) -> bool:
    """Ask for kernel receive stamps (Linux); elsewhere the read time stands in for the arrival time."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        return True
    except OSError:
        return False


@dataclass(frozen=True)
class EmulatorConfig:
    bridge: Endpoint  # where the sensor frames go
    listen: Endpoint  # where the torque commands arrive
    watchdog_periods: int = DEFAULT_WATCHDOG_PERIODS
    fallback_ramp_s: float = DEFAULT_FALLBACK_RAMP_S
    fault: SensorFault = SensorFault()
    spin_ns: int = SPIN_NS
    start_timeout_s: float = LINK_START_TIMEOUT_S


@dataclass
class EmulatorCounters:
    mismatched_commands: int = 0  # accepted telegrams echoing no sent (sample_time, sample_index)
    foreign_commands: int = 0  # datagrams from another address or port than the bridge's: dropped
    degraded_commands: int = 0  # mode fallback or a fault flag: the controller says it is degraded
    send_errors: int = 0
    fallback_events: list[dict[str, Any]] = field(default_factory=list)


class PccEmulator:
    """One run of a scenario behind the telegrams; `run(out_dir)` returns the summary it writes."""

    def __init__(self, scenario: Scenario, text: str, config: EmulatorConfig):
        self.scenario, self.text, self.config = scenario, text, config
        self.clock: Callable[[], int] = time.perf_counter_ns
        plant = SimPlant(scenario, config.fault)
        self.sim = plant.sim
        self.pcc = PccSupervisor(
            PccConfig.for_train(
                self.sim.params,
                scenario.pcc_rate_hz,
                watchdog_periods=config.watchdog_periods,
                fallback_ramp_s=config.fallback_ramp_s,
            )
        )
        self.port = SimPort(plant, self.pcc)
        self.loop = PccLoop(
            self.port,
            self._send,
            realtime=True,
            period_ns=self.pcc.config.period_ns,
            link_timeout_ns=int(config.start_timeout_s * 1e9),
            prepare=self._prepare,
            end=self._ended,
            clock_started=self._clock_started,
            clock=self.clock,
        )
        self.sender = TelegramSender(SENSOR_FRAME_COM_ID)
        self.receiver: TelegramReceiver[TorqueCommandFrame] = TelegramReceiver(TORQUE_COMMAND_COM_ID)
        self.counters = EmulatorCounters()
        self.sock = open_udp(config.listen, "--listen")
        self.sock.setblocking(False)
        self._kernel_stamps = _kernel_receive_stamps(self.sock)
        self._sent: OrderedDict[int, int] = OrderedDict()  # stamp -> sample index of recent samples
        self.stop_requested = False
        self.wall_s = self.cpu_s = 0.0
        self._cpu_started: float | None = None
        self._flags = 0
        self._last_valid: int | None = None

    # ------------------------------------------------------------ the loop
    def run(self, out_dir: Path) -> dict[str, Any]:
        """Tick to the end of the scenario (or a stop request); writes the truth bag and the summary."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        started = self.clock()
        self._truth = TruthLog(self.scenario.periods)
        loop = self.loop
        try:
            loop.start()
            while not self.stop_requested and loop.running:
                self._wait_until_due()
                self._take_commands()  # those that came in the last moment before the tick
                loop.tick()
            if self._cpu_started is not None:
                self.cpu_s = time.process_time() - self._cpu_started
        finally:
            self.wall_s = (self.clock() - started) * 1e-9
            self.sock.close()
            self._truth.write(out_dir / TRUTH_BAG, self.text)
        summary = self.summary()
        (out_dir / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n")
        return summary

    def _wait_until_due(self) -> None:
        """Take commands (loop.command: in lock-step the next frame goes out at once; with the clock running the
        period closes as soon as its command is in) until the loop's tick is due: select() while it is more
        than spin_ns away (at most STOP_CHECK_S at a time), then spin."""
        sock, spin, loop = self.sock, self.config.spin_ns, self.loop
        while not self.stop_requested and (due := loop.due_ns) is not None and (remaining := due - self.clock()) > 0:
            if remaining > spin:
                readable, _, _ = select.select([sock], [], [], min((remaining - spin) * 1e-9, STOP_CHECK_S))
                if not readable:
                    continue
            self._take_commands()

    def _clock_started(self) -> None:
        self._cpu_started = time.process_time()

    def _prepare(self, sample: SimSample) -> tuple[int, bytes, Any]:
        """Sample k's telegram (with the PCC flags of period k-1), ready for its tick."""
        k = self.pcc.counters.periods
        self._closed(k - 1)
        frame = sensor_frame_from_measurements(
            sample.measurements, sample_index=k, notch=sample.notch, pcc_flags=self._flags
        )
        self._remember(sample.stamp_ns, k)
        return sample.stamp_ns, self.sender.encode(encode_sensor_frame(frame)), sample.truth

    def _ended(self) -> None:
        self._closed(self.pcc.counters.periods - 1)

    def _closed(self, period: int) -> None:
        """Period `period` was closed (none before the first sample): its flags and fallback events."""
        outcome = self.port.outcome
        if outcome is None:
            return
        self._last_valid = period if outcome.valid_command else self._last_valid
        self._note_fallback(outcome, period, self._last_valid)
        self._flags = (PCC_FALLBACK_ACTIVE if outcome.fallback else 0) | (
            0 if outcome.valid_command else PCC_COMMAND_MISSED
        )

    def _send(self, prepared: tuple[int, bytes, Any], timed: bool) -> None:
        """Send the prepared frame; `timed`: its latency counts (not before the clock starts: no deadline)."""
        stamp, telegram, truth = prepared
        if timed:
            self.pcc.sample_sent(stamp, self.clock())  # before the send: the answer may come before it returns
        try:
            self.sock.sendto(telegram, (self.config.bridge.host, self.config.bridge.port))
        except OSError:
            self.counters.send_errors += 1
        self._truth.append(truth)

    def _take_commands(self) -> None:
        """Every command waiting, each with its arrival time: the kernel's receive time where it gives one
        (a command that arrived before the deadline counts as on time even if this process was late)."""
        sock = self.sock
        clock_offset = time.time_ns() - self.clock() if self._kernel_stamps else 0
        while True:
            try:
                data, ancillary, _, source = sock.recvmsg(MAX_DATAGRAM, _ANCILLARY_SPACE)
            except (BlockingIOError, ConnectionRefusedError):
                return
            if source != (self.config.bridge.host, self.config.bridge.port):  # a PCC hears its controller only
                self.counters.foreign_commands += 1
                continue
            now = self.clock()
            arrival = now
            for level, kind, payload in ancillary:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(payload)
                    arrival = min(now, sec * 1_000_000_000 + nsec - clock_offset)
            command = self.receiver.receive(data, arrival)
            if command is None:
                continue
            if self._sent.get(command.sample_time_ns) != command.sample_index:
                self.counters.mismatched_commands += 1
                continue
            if command.mode == MODE_FALLBACK or command.fault_flags != FAULT_NONE:
                self.counters.degraded_commands += 1
            self.loop.command(
                command.sample_time_ns, command.torque_setpoint, command.mode, command.fault_flags, arrival_ns=arrival
            )

    def _remember(self, stamp_ns: int, index: int) -> None:
        self._sent[stamp_ns] = index
        while len(self._sent) > self.pcc.config.latency_keep:
            self._sent.popitem(last=False)

    def _note_fallback(self, outcome: PeriodOutcome, period: int, last_valid: int | None) -> None:
        events = self.counters.fallback_events
        if outcome.entered_fallback and len(events) < MAX_EVENTS:
            events.append(
                {"entered_period": period, "last_valid_period": last_valid, "zero_period": None, "resumed_period": None}
            )
        elif events and events[-1]["resumed_period"] is None and events[-1]["entered_period"] <= period:
            if outcome.resumed:
                events[-1]["resumed_period"] = period
            elif outcome.fallback and events[-1]["zero_period"] is None and not outcome.torque.any():
                events[-1]["zero_period"] = period

    # ------------------------------------------------------------ reporting
    def summary(self) -> dict[str, Any]:
        c = self.counters
        periods = self.pcc.counters.periods
        return {
            "node": NAME,
            "scenario": self.scenario.name,
            "pcc_rate_hz": self.scenario.pcc_rate_hz,
            "bridge": self.config.bridge.url,
            "listen": self.config.listen.url,
            "finished": self.sim.finished,
            **self.pcc.summary(),
            "wall_s": self.wall_s,
            "periods_per_s": periods / self.wall_s if self.wall_s > 0 else None,
            **self.loop.summary(),
            "start_timeout_s": self.config.start_timeout_s,
            "watchdog_periods": self.config.watchdog_periods,
            "fallback_ramp_s": self.config.fallback_ramp_s,
            "cpu_s": self.cpu_s,
            "cpu_per_period_s": self.cpu_s / periods if periods else None,
            "mismatched_commands": c.mismatched_commands,
            "foreign_commands": c.foreign_commands,
            "degraded_commands": c.degraded_commands,
            "send_errors": c.send_errors,
            "receiver": asdict(self.receiver.counters),
            "fallback_events": c.fallback_events,
        }


# ---------------------------------------------------------------- command line
class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, no usage block
        print(f"{NAME}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = _Parser(prog="python -m loco_sim.pcc_emulator", description=__doc__.splitlines()[0])
    parser.add_argument("scenario", type=Path, help="scenario file (config/scenarios/)")
    parser.add_argument("--bridge", required=True, help="HOST:PORT of the bridge (sensor frames go there)")
    parser.add_argument(
        "--listen",
        default=f"0.0.0.0:{PD_UDP_PORT}",
        help=f"HOST:PORT to receive the torque commands on (default 0.0.0.0:{PD_UDP_PORT})",
    )
    parser.add_argument("--out", type=Path, required=True, help=f"run directory: {TRUTH_BAG}/ and {SUMMARY_FILE}")
    parser.add_argument(
        "--fallback-periods",
        type=int,
        default=DEFAULT_WATCHDOG_PERIODS,
        help=f"periods without a valid command before the fallback (default {DEFAULT_WATCHDOG_PERIODS})",
    )
    parser.add_argument(
        "--fallback-ramp-s",
        type=float,
        default=DEFAULT_FALLBACK_RAMP_S,
        help=f"fallback ramp to zero torque, s (default {DEFAULT_FALLBACK_RAMP_S})",
    )
    parser.add_argument("--fault", choices=FAULT_KINDS, default="none", help="sensor fault switch (loco_sim.faults)")
    parser.add_argument("--fault-start-s", type=float, default=0.0, help="fault window start, s (simulation time)")
    parser.add_argument("--fault-end-s", type=float, default=0.0, help="fault window end, s (simulation time)")
    parser.add_argument(
        "--start-timeout-s",
        type=float,
        default=LINK_START_TIMEOUT_S,
        help="start the clock this long after the first frame even if the link is not up, s "
        f"(default {LINK_START_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--spin-us",
        type=float,
        default=SPIN_NS / 1000,
        help=f"spin this long before each tick instead of sleeping, µs (default {SPIN_NS // 1000})",
    )
    return parser.parse_args(argv)


def build(args: argparse.Namespace) -> PccEmulator:
    scenario = load_scenario(args.scenario)
    if args.spin_us < 0:
        raise LocoError(f"--spin-us: must be >= 0, got {args.spin_us:g}")
    if not args.start_timeout_s > 0:
        raise LocoError(f"--start-timeout-s: must be > 0, got {args.start_timeout_s:g}")
    if (Path(args.out) / TRUTH_BAG).exists():
        raise LocoError(f"{Path(args.out) / TRUTH_BAG}: already exists (choose a new --out directory)")
    config = EmulatorConfig(
        bridge=Endpoint.parse(args.bridge, "--bridge"),
        listen=Endpoint.parse(args.listen, "--listen"),
        watchdog_periods=args.fallback_periods,
        fallback_ramp_s=args.fallback_ramp_s,
        fault=SensorFault(args.fault, args.fault_start_s, args.fault_end_s),
        spin_ns=int(args.spin_us * 1000),
        start_timeout_s=args.start_timeout_s,
    )
    try:
        return PccEmulator(scenario, Path(args.scenario).read_text(), config)
    except ValueError as error:  # the supervisor's policy checks (PccConfig)
        raise LocoError(f"--fallback-periods/--fallback-ramp-s: {error}") from None


def main(argv: list[str] | None = None) -> int:
    precise_timeouts()
    args = parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        emulator = build(args)
    except LocoError as error:
        print(f"{NAME}: error: {' '.join(str(error).split())}", file=sys.stderr)
        return 1
    freeze_startup_heap()  # a process setting, so here and not in run(), which tests call in-process

    def on_signal(signum: int, frame: FrameType | None) -> None:
        emulator.stop_requested = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print(
        f"{NAME}: {emulator.scenario.name}, {emulator.scenario.periods} periods at "
        f"{emulator.scenario.pcc_rate_hz:g} Hz: frames to {emulator.config.bridge.url}, commands on "
        f"{emulator.config.listen.url}",
        flush=True,
    )
    summary = emulator.run(args.out)
    latency = summary["latency_s"]
    print(
        f"{NAME}: {summary['periods']} periods in {summary['wall_s']:.2f} s; deadline misses "
        f"{summary['deadline_misses']}, fallback periods {summary['fallback_periods']}, latency p50/p99 "
        f"{1e3 * (latency['p50'] or 0):.3f}/{1e3 * (latency['p99'] or 0):.3f} ms",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
