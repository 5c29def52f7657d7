"""The bridge's side of the PCC link, ROS-free: socket, receive rules, commands, link state.

One `TrdpPort` per bridge (the loco_pcc.PccPort of a real PCC, driven by loco_pcc.PccLoop):
a UDP socket bound to the bridge's address (sensor frames in, torque commands out, as TRDP's PD
port 17224 does both), loco_trdp's TelegramReceiver and TelegramSender, and the rules the
bridge node applies before it publishes anything
(docs/pcc-link.md, "Bridge node and emulator"):

- **Only the PCC is heard.** A datagram from another source address than the PCC's (or
  another port, when `pcc_source_port` is set) is dropped before the receiver and counted.
- **Published samples.** A sensor frame becomes a `Sample` only if the receiver accepts it
  (header, FCS, comId, length, sequence) and it is fresh: its sample index and sample time
  are later than the last published ones, and its transit delay exceeds the smallest recent
  delay by no more than the timeout (`SampleFreshness`). Its contents are checked against
  the contract (`loco_trdp.datasets.checked_sensor_frame`): a non-finite value or an out-of-range notch
  sent as valid is published as invalid (NaN; no notch) and counted. Nothing else is ever
  published: no held value for a lost telegram, nothing while the link is timed out. When
  several frames are waiting (the bridge fell behind), only the newest is published, the
  older ones are counted as `superseded` (as the nodes' depth-1 inputs do).
- **Commands.** A torque command is sent only if it answers the newest published sample
  and that sample has no answer yet; anything else is counted as a stale command and not
  sent (the PCC would reject it). A published sample replaced by the next one before its
  command came is counted `unanswered_samples`.
- **Stopping.** `stop()` answers the newest frame with one zero-torque command (mode
  fallback) at once and takes no more frames (its docstring has the rule).
- **Link state** (`status()`, about the time since the previous call): OK, WARN, ERROR or
  STALE, the names of diagnostic_msgs/DiagnosticStatus levels; the rules are in
  `LinkStatus`'s docstring.

Threads: `read_sample()` runs in one thread (the node's loop or the loop's read thread),
`write_command()` and `status()` in the executor's; a lock guards the shared state.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from array import array
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from loco_core.signals import MODE_FALLBACK, Measurements
from loco_trdp.datasets import (
    PCC_COMMAND_MISSED,
    PCC_FALLBACK_ACTIVE,
    SENSOR_FRAME_COM_ID,
    TORQUE_COMMAND_COM_ID,
    SensorFrame,
    TorqueCommandFrame,
    checked_measurements,
    encode_torque_command,
)
from loco_trdp.sequence import ReceiverCounters, TelegramReceiver, TelegramSender
from loco_trdp.telegram import DEFAULT_TIMEOUT_NS, PD_UDP_PORT
from loco_trdp.udp import MAX_DATAGRAM, Endpoint, LinkError, open_udp, route_address

# ------------------------------------------------------------------ samples
FRESH, STALE, REPEATED_INDEX, BACKWARDS_INDEX = "fresh", "stale", "repeated sample_index", "backwards sample_index"
"""SampleFreshness's verdicts."""


@dataclass(frozen=True)
class Sample:
    """One sensor frame, as the bridge publishes it (Measurements: NaN where a validity bit is clear)."""

    measurements: Measurements
    sample_index: int
    notch: int | None  # the frame's notch when VALID_NOTCH is set
    notch_changed: bool  # a valid notch different from the last published one
    radar_new: bool  # the frame carries a radar sample not published before
    pcc_flags: int
    received_ns: int  # local clock (perf_counter_ns) when the datagram was read

    @property
    def stamp_ns(self) -> int:
        return self.measurements.stamp_ns


class SampleFreshness:
    """Is a sensor frame fresh enough to publish? Sample times in the PCC's clock, receive times in ours.

    The two clocks are not synchronised, so a sample's age cannot be read off its stamp.
    What can be measured is its transit delay in excess of the smallest delay seen recently:
    offset = received - sample_time is constant for a punctual PCC (whatever the clocks'
    offset), grows by the delay of a late telegram, and drifts slowly with the clocks'
    rates. A frame is fresh when its sample time is after the last published one and its
    excess delay is at most `timeout_ns`. The reference is the smallest offset of the
    current and the previous bucket, each one timeout long, so it follows a drift of the
    offset (a PCC clock slower than ours, or an emulator whose simulation time lags after
    skipped ticks) of up to half the rate of time itself, while a late telegram or the
    backlog after a stall of the bridge is measured against the offset from before it:
    buckets roll over only when frames arrive, so after an outage the reference is still
    the one from before it.

    The sample index must grow too: a repeated or older one is not fresh whatever its stamp
    (REPEATED_INDEX, BACKWARDS_INDEX).

    A publisher restart (sequence counter 0, `restart()`) starts afresh. So does a stream
    that keeps arriving in sequence but has been judged not fresh for longer than the
    timeout (a PCC that restarted with a new clock or index from a non-zero counter): as the
    receiver's resync after a timeout, one timeout later.
    """

    def __init__(self, timeout_ns: int):
        self.timeout_ns = timeout_ns
        self.restart()

    def restart(self) -> None:
        self.last_stamp: int | None = None
        self.last_index: int | None = None
        self._buckets: list[int] = []  # [previous min, current min] offsets
        self._bucket_start: int | None = None
        self._stale_since: int | None = None

    def excess_delay_ns(self, stamp_ns: int, received_ns: int) -> int:
        offset = received_ns - stamp_ns
        return offset - min(self._buckets) if self._buckets else 0

    def check(self, stamp_ns: int, received_ns: int, sample_index: int | None = None) -> bool:
        """True (and remembered as published) if the frame is fresh; False otherwise."""
        return self.verdict(stamp_ns, received_ns, sample_index) == FRESH

    def verdict(self, stamp_ns: int, received_ns: int, sample_index: int | None = None) -> str:
        """FRESH (and remembered as published), REPEATED_INDEX, BACKWARDS_INDEX or STALE."""
        offset = received_ns - stamp_ns
        verdict = self._judge(stamp_ns, received_ns, sample_index)
        if verdict != FRESH:
            if self._stale_since is None:
                self._stale_since = received_ns
            if received_ns - self._stale_since <= self.timeout_ns:
                return verdict
            self.restart()  # not fresh for longer than the timeout: start afresh
        self._stale_since = None
        self.last_stamp = stamp_ns
        self.last_index = sample_index
        if self._bucket_start is None or received_ns - self._bucket_start >= self.timeout_ns:
            self._buckets = self._buckets[-1:] + [offset]
            self._bucket_start = received_ns
        else:
            self._buckets[-1] = min(self._buckets[-1], offset)
        return FRESH

    def _judge(self, stamp_ns: int, received_ns: int, sample_index: int | None) -> str:
        if sample_index is not None and self.last_index is not None and sample_index <= self.last_index:
            return REPEATED_INDEX if sample_index == self.last_index else BACKWARDS_INDEX
        if self.last_stamp is not None and stamp_ns <= self.last_stamp:
            return STALE
        return FRESH if self.excess_delay_ns(stamp_ns, received_ns) <= self.timeout_ns else STALE


# ------------------------------------------------------------------ latency
class Latencies:
    """Sample received -> its command sent (local clock): per status window and in total."""

    def __init__(self) -> None:
        self.window: list[int] = []
        self.total = array("q")

    def add(self, ns: int) -> None:
        self.window.append(ns)
        self.total.append(ns)

    @staticmethod
    def percentiles(values: Sequence[int]) -> dict[str, float | None]:
        if not len(values):
            return {"p50": None, "p99": None, "max": None, "count": 0}
        lat = np.asarray(values, dtype=float) * 1e-9
        p50, p99 = np.percentile(lat, (50, 99))  # one sort for both: status() runs in the PCC loop
        return {"p50": float(p50), "p99": float(p99), "max": float(lat.max()), "count": int(lat.size)}

    def take_window(self) -> dict[str, float | None]:
        window, self.window = self.window, []
        return self.percentiles(window)


# ------------------------------------------------------------------ loop stalls
class LoopGaps:
    """How long the reading loop stayed away from the socket between two reads, and why.

    A stall is an absence longer than the PCC period: the frames that arrived meanwhile can
    only be superseded (one command per frame the graph sees, none late). The reading thread's
    CPU time over the stall tells its kind: a thread that had the CPU for less than half of it
    was descheduled (the OS gave the core to another process), otherwise it was busy in this
    process (a long callback, the collector, a chunk of the composed recorder).
    """

    def __init__(self, period_ns: int, clock: Callable[[], int]):
        self.period_ns, self.clock = period_ns, clock
        self.stalls = self.descheduled = 0
        self.max_ns = self.max_cpu_ns = 0
        self._left: tuple[int, int] | None = None

    def enter(self) -> None:
        if self._left is None:
            return
        away, cpu = self.clock() - self._left[0], time.thread_time_ns() - self._left[1]
        if away > self.period_ns:
            self.stalls += 1
            self.descheduled += 2 * cpu < away
            if away > self.max_ns:
                self.max_ns, self.max_cpu_ns = away, cpu

    def leave(self, exchanging: bool) -> None:
        """Back from a read; `exchanging`: frames have come (before the first, an absence is start-up)."""
        self._left = (self.clock(), time.thread_time_ns()) if exchanging else None

    def forget(self) -> None:
        """The loop stops (or starts) on purpose: the next absence is not a stall."""
        self._left = None


# ------------------------------------------------------------------ the link
LINK_PARAMETERS: dict[str, tuple[Any, str, dict[str, Any]]] = {  # the bridge node's: LinkConfig.from_parameters
    "pcc_address": ("127.0.0.1", "IPv4 address of the PCC (torque commands go there)", {}),
    "pcc_port": (PD_UDP_PORT, "UDP port of the PCC's command subscriber", {"minimum": 1, "maximum": 65535}),
    "pcc_source_port": (
        0,
        "UDP port the PCC sends its sensor frames from: a frame from another port is dropped "
        "(0: any port of pcc_address)",
        {"minimum": 0, "maximum": 65535},
    ),
    "local_address": (
        "",
        "IPv4 address the bridge binds (sensor frames arrive there; empty: the address that "
        "routes to pcc_address; 0.0.0.0: every interface)",
        {},
    ),
    "local_port": (PD_UDP_PORT, "UDP port the bridge binds (0: any free port)", {"minimum": 0, "maximum": 65535}),
    "timeout_s": (
        DEFAULT_TIMEOUT_NS * 1e-9,
        "no fresh sensor frame for this long: link STALE; a frame delayed by more is not published, s",
        {"minimum": 0.001, "maximum": 10.0},
    ),
    "zero_torque_s": (
        0.01,
        "on deactivate, shutdown or error: the newest frame gets a zero-torque command; when "
        "it has its answer already, wait this long for the next one (at least a PCC period), s",
        {"minimum": 0.0, "maximum": 1.0},
    ),
}


@dataclass(frozen=True)
class LinkConfig:
    local: Endpoint  # where the bridge receives sensor frames (and sends from)
    pcc: Endpoint  # where the PCC receives torque commands
    period_ns: int  # the PCC period (latency above it: WARN)
    timeout_ns: int = DEFAULT_TIMEOUT_NS
    zero_torque_ns: int = 10_000_000  # stop(): longest wait for a frame to answer with zero torque
    pcc_source_port: int = 0  # sensor frames only from this port of the PCC's address (0: any port)

    def __post_init__(self) -> None:
        if self.period_ns <= 0:
            raise LinkError(f"PCC period: must be positive, got {self.period_ns} ns")
        if self.timeout_ns <= 0:
            raise LinkError(f"timeout: must be positive, got {self.timeout_ns} ns")
        if self.zero_torque_ns < 0:
            raise LinkError(f"zero-torque time: must be >= 0, got {self.zero_torque_ns} ns")
        if not 0 <= self.pcc_source_port <= 65535:
            raise LinkError(f"PCC source port: {self.pcc_source_port} is not in 0..65535")

    @classmethod
    def from_parameters(cls, p: Mapping[str, Any], pcc_rate_hz: float) -> "LinkConfig":
        """The bridge node's parameters (config/loco_pcc_bridge.yaml); a bad one is a LinkError naming it."""
        pcc = Endpoint.make(p["pcc_address"], p["pcc_port"], "parameter pcc_address/pcc_port")
        return cls(
            local=Endpoint.make(
                p["local_address"] or route_address(pcc),
                p["local_port"],
                "parameter local_address/local_port",
                any_port=True,
            ),
            pcc=pcc,
            period_ns=int(round(1e9 / pcc_rate_hz)),
            timeout_ns=int(round(p["timeout_s"] * 1e9)),
            zero_torque_ns=int(round(p["zero_torque_s"] * 1e9)),
            pcc_source_port=p["pcc_source_port"],
        )

    def hears(self, source: tuple[str, int]) -> str | None:
        """None if a datagram from `source` is the PCC's; else the counter of the cause."""
        if source[0] != self.pcc.host:
            return "foreign_address"
        if self.pcc_source_port and source[1] != self.pcc_source_port:
            return "foreign_port"
        return None


@dataclass
class LinkCounters:
    """The bridge's own counts (the receiver's are in ReceiverCounters)."""

    foreign_address: int = 0  # datagrams from another address than the PCC's: dropped unread
    foreign_port: int = 0  # datagrams from the PCC's address but not its pcc_source_port: dropped
    published: int = 0  # samples the graph got
    stale_samples: int = 0  # accepted frames not published: sample time not after the last one, or too late
    repeated_sample_index: int = 0  # accepted frames not published: the last published sample_index again
    backwards_sample_index: int = 0  # accepted frames not published: a sample_index before the last published one
    non_finite_values: int = 0  # values sent as valid that were NaN or +-inf: published as NaN
    out_of_range_notch: int = 0  # frames with a valid notch outside 0..8: published without a notch
    superseded: int = 0  # fresh frames not published because a newer one was waiting
    unanswered_samples: int = 0  # published samples replaced by the next before their command came
    restarts: int = 0  # publisher restarts seen (sequence counter back to 0)
    pcc_command_missed: int = 0  # frames whose PCC_COMMAND_MISSED flag was set
    pcc_fallback: int = 0  # frames whose PCC_FALLBACK_ACTIVE flag was set
    commands_sent: int = 0
    stale_commands: int = 0  # commands not sent: not for the newest sample, or already answered
    zero_commands: int = 0  # zero-torque commands sent while stopping
    dropped_at_stop: int = 0  # frames read while stopping and not answered (an older one than the newest)
    send_errors: int = 0


@dataclass(frozen=True)
class LinkStatus:
    """The link over one status window (since the previous `status()`).

    Rules, in this order:
    - ERROR: telegrams arrived but no sample could be published for the timeout (every one
      rejected or stale: e.g. a PCC sending another comId or layout); a send error; or the
      PCC reported its fallback torque (its command watchdog tripped) in a frame.
    - STALE: no sample published within the timeout (none arrives: PCC down, cable, address).
    - WARN: any lost, duplicated, reordered or rejected telegram, datagram from another
      source, stale, superseded or unanswered sample, repeated or backwards sample index,
      frame content cleared (non-finite value, out-of-range notch), stale command or
      PCC-reported missed command in the window; or the p99 of sample received -> command
      sent above the PCC period.
    - OK otherwise.
    """

    state: str
    message: str
    values: dict[str, str] = field(default_factory=dict)
    pcc_time_ns: int = 0  # the PCC's clock now, estimated from the newest sample (0 before one)


class TrdpPort:
    """The PCC's side as the bridge sees it, a loco_pcc.PccPort on the PCC's clock (the module docstring has
    the rules)."""

    paced = True

    def __init__(self, config: LinkConfig, *, clock: Callable[[], int] = time.perf_counter_ns):
        self.config = config
        self.clock = clock
        self.receiver: TelegramReceiver[SensorFrame] = TelegramReceiver(
            SENSOR_FRAME_COM_ID, timeout_ns=config.timeout_ns
        )
        self.sender = TelegramSender(TORQUE_COMMAND_COM_ID)
        self.freshness = SampleFreshness(config.timeout_ns)
        self.counters = LinkCounters()
        self.latency = Latencies()
        self.gaps = LoopGaps(config.period_ns, clock)
        self.sock: socket.socket | None = None
        self._lock = threading.Lock()
        self._newest: Sample | None = None  # the newest published sample
        self._answered = False  # a command for it has been sent
        self._last_notch: int | None = None
        self._last_radar_ns: int | None = None
        self._window_start = (ReceiverCounters(), LinkCounters())
        self._stalls_window_start = (0, 0)
        self._last_published_at: int | None = None
        self._first_received_at: int | None = None
        self.last_send_error: str | None = None
        self.status_waiting = False  # status_due() deferred the status to the next command
        self._sent_at_status = 0

    # ------------------------------------------------------------ socket
    def open(self) -> None:
        if self.sock is None:
            self.sock = open_udp(self.config.local, "bridge address")

    @property
    def bound(self) -> Endpoint:
        if self.sock is None:
            raise LinkError("the bridge's UDP endpoint is closed")
        host, port = self.sock.getsockname()
        return Endpoint(host, port)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def restart_exchange(self) -> None:
        """Forget the sequence and sample state (on activation): the next frame counts as a first one."""
        with self._lock:
            self.receiver.reset()
            self.freshness.restart()
            self._newest, self._answered = None, False
            self._last_notch = self._last_radar_ns = None
            self._last_published_at = self._first_received_at = None
        self.gaps.forget()
        self._drain_socket()

    def _drain_socket(self) -> None:
        """Discard what queued while the exchange was stopped."""
        sock = self.sock
        if sock is None:
            return
        sock.setblocking(False)
        try:
            while True:
                sock.recv(MAX_DATAGRAM)
        except (BlockingIOError, OSError):
            pass

    # ------------------------------------------------------------ receiving
    def _read(self, block_s: float | None, *, limit: int | None = None) -> list[Datagram]:
        """Every datagram waiting, up to `limit` (waiting up to `block_s` for the first one; None or 0: do not wait)."""
        sock = self.sock
        datagrams: list[Datagram] = []
        if sock is None:
            return datagrams
        self.gaps.enter()
        try:
            if block_s:
                sock.settimeout(block_s)
                datagrams.append((*sock.recvfrom(MAX_DATAGRAM), self.clock()))
            sock.setblocking(False)
            while limit is None or len(datagrams) < limit:
                datagrams.append((*sock.recvfrom(MAX_DATAGRAM), self.clock()))
        except (BlockingIOError, TimeoutError):
            pass
        except ConnectionRefusedError:  # ICMP port unreachable after an earlier send: not ours to stop on
            pass
        except OSError:
            if sock.fileno() != -1:
                raise
            # closed under us (deactivate or shutdown while a poll or the receive thread was in here)
        self.gaps.leave(self._first_received_at is not None or bool(datagrams))
        return datagrams

    def read_sample(self, deadline_ns: int | None) -> Sample | None:
        """Read what has arrived (waiting for the first datagram until `deadline_ns` at most; None: no wait) and
        `accept` it."""
        return self.accept(self._read(None if deadline_ns is None else max(0, deadline_ns - self.clock()) * 1e-9))

    def accept(self, datagrams: Sequence[Datagram]) -> Sample | None:
        """(datagram, source address, receive time) in arrival order through the source filter, the
        receiver and the freshness rules.

        Every datagram is counted; the newest fresh sample among them is returned (to be
        published), the older fresh ones count as superseded.
        """
        newest, superseded = self._newest_of(datagrams)
        if newest is not None:
            with self._lock:
                self.counters.superseded += superseded
                self._published(newest)
        return newest

    def _newest_of(self, datagrams: Sequence[Datagram]) -> tuple[Sample | None, int]:
        """The newest fresh sample among the datagrams, and how many older fresh ones it replaces."""
        newest, older = None, 0
        for data, source, received in datagrams:
            sample = self.handle(data, received, source)
            if sample is not None:
                older += newest is not None
                newest = sample
        return newest, older

    def _published(self, sample: Sample, *, answered: bool = False) -> None:
        """`sample` is the newest published one now (under the lock)."""
        self.counters.published += 1
        if self._newest is not None and not self._answered:
            self.counters.unanswered_samples += 1
        self._newest, self._answered = sample, answered
        self._last_published_at = sample.received_ns
        if sample.radar_new:
            self._last_radar_ns = sample.measurements.radar_stamp_ns
        if sample.notch_changed:
            self._last_notch = sample.notch

    def handle(self, datagram: bytes, received_ns: int, source: tuple[str, int]) -> Sample | None:
        """One datagram from `source` through the source filter, the receiver, the freshness rules and
        the content check: a Sample to publish, or None."""
        with self._lock:
            foreign = self.config.hears(source)
            if foreign is not None:
                setattr(self.counters, foreign, getattr(self.counters, foreign) + 1)
                return None
            if self._first_received_at is None:
                self._first_received_at = received_ns
            restarts_before = self.receiver.counters.resyncs
            frame = self.receiver.receive(datagram, received_ns)
            if frame is None:
                return None
            header = self.receiver.last_header
            restarted = self.receiver.counters.resyncs != restarts_before
            if restarted and header is not None and header.sequence_counter == 0:
                self.counters.restarts += 1
                self.freshness.restart()
                self._last_notch = self._last_radar_ns = None
            if frame.pcc_flags & PCC_COMMAND_MISSED:
                self.counters.pcc_command_missed += 1
            if frame.pcc_flags & PCC_FALLBACK_ACTIVE:
                self.counters.pcc_fallback += 1
            verdict = self.freshness.verdict(frame.sample_time_ns, received_ns, frame.sample_index)
            if verdict != FRESH:
                counter = _NOT_FRESH_COUNTERS[verdict]
                setattr(self.counters, counter, getattr(self.counters, counter) + 1)
                return None
            measurements, notch, cleared = checked_measurements(frame)
            if cleared:
                self.counters.non_finite_values += cleared.non_finite_values
                self.counters.out_of_range_notch += cleared.notch_out_of_range
            radar_new = self._last_radar_ns is None or frame.radar_time_ns > self._last_radar_ns
            return Sample(
                measurements=measurements,
                sample_index=frame.sample_index,
                notch=notch,
                notch_changed=notch is not None and notch != self._last_notch,
                radar_new=radar_new,
                pcc_flags=frame.pcc_flags,
                received_ns=received_ns,
            )

    # ------------------------------------------------------------ commands
    def write_command(
        self, stamp_ns: int, torque: Sequence[float], mode: int, fault_flags: int, now_ns: int = 0
    ) -> bool:
        """Send the command if it answers the newest published sample (first answer only); else count it stale.
        (Its latency is measured on the link's clock, from the sample's receipt to the send.)"""
        with self._lock:
            newest = self._newest
            if newest is None or stamp_ns != newest.stamp_ns or self._answered:
                self.counters.stale_commands += 1
                return False
            self._answered = True
        frame = TorqueCommandFrame(
            sample_time_ns=stamp_ns,
            sample_index=newest.sample_index,
            torque_setpoint=(float(torque[0]), float(torque[1]), float(torque[2]), float(torque[3])),
            mode=int(mode),
            fault_flags=int(fault_flags),
        )
        if not self._send(frame):
            return False
        with self._lock:
            self.latency.add(self.clock() - newest.received_ns)
            self.counters.commands_sent += 1
        return True

    def _send(self, frame: TorqueCommandFrame) -> bool:
        sock = self.sock
        if sock is None:
            return False
        try:
            telegram = self.sender.encode(encode_torque_command(frame))
            sock.sendto(telegram, (self.config.pcc.host, self.config.pcc.port))
            return True
        except OSError as error:
            with self._lock:
                self.counters.send_errors += 1
            self.last_send_error = f"send to {self.config.pcc.url}: {error.strerror or error}"
            return False

    def _send_zero(self, sample: Sample) -> None:
        frame = TorqueCommandFrame(
            sample_time_ns=sample.stamp_ns,
            sample_index=sample.sample_index,
            torque_setpoint=(0.0, 0.0, 0.0, 0.0),
            mode=MODE_FALLBACK,
        )
        if self._send(frame):
            with self._lock:
                self.counters.zero_commands += 1

    def stop(self, publish: Callable[[Sample], None]) -> Sample | None:
        """Answer the newest frame with one zero-torque command (mode fallback) at once; take no more.

        The newest frame is the newest fresh one waiting in the socket; if none waits, the
        newest published sample when it has no answer yet; else the first fresh frame to
        arrive within zero_torque_ns (the PCC's next tick). A frame the graph has not seen is
        first handed to `publish` (counted published), so that a recording holds every frame
        that was answered; the older fresh frames waiting are counted `dropped_at_stop`, every
        datagram read is counted as always. From the start of the stop, no command of the graph
        is sent (stale). Afterwards the PCC holds the zero torque and, once its watchdog trips,
        ramps from zero to zero. Returns the sample answered (None: nothing to answer).
        """
        with self._lock:
            newest, answered = self._newest, self._answered
            self._answered = True
        self.gaps.forget()  # the stop itself is no stall
        final, older = self._newest_of(self._read(None))
        if final is None and (newest is None or answered):
            final, older = self._next_fresh(self.config.zero_torque_ns)
        if final is not None:
            with self._lock:
                self._answered = answered  # so that an unanswered `newest` is counted as such
                self._published(final, answered=True)
            publish(final)
        elif newest is not None and not answered:
            final = newest
        with self._lock:
            self.counters.dropped_at_stop += older
        if final is not None:
            self._send_zero(final)
        return final

    def _next_fresh(self, wait_ns: int) -> tuple[Sample | None, int]:
        """The first fresh sample to arrive within wait_ns (and the fresh ones read with it)."""
        end = self.clock() + wait_ns
        while self.sock is not None and (remaining := end - self.clock()) > 0:
            found, older = self._newest_of(self._read(remaining * 1e-9))
            if found is not None:
                return found, older
        return None, 0

    # ------------------------------------------------------------ state
    def exchanging(self) -> bool:
        """A sample was published within the timeout (its command may follow)."""
        published_at = self._last_published_at
        return published_at is not None and self.clock() - published_at <= self.config.timeout_ns

    def status_due(self) -> bool:
        """The status period is up: True, make the status now; False, right after the next command sent
        (`status_waiting`): while commands flow, in the loop's slack before the next frame (building and
        publishing it takes some 0.3-1 ms, most of a 1 kHz period). At once when no command came since the
        last status, or when one was already waiting for a command that did not come."""
        if self.exchanging() and self.counters.commands_sent != self._sent_at_status and not self.status_waiting:
            self.status_waiting = True
            return False
        return True

    def status(self, now_ns: int | None = None) -> LinkStatus:
        """The link state over the window since the previous call (see LinkStatus)."""
        now = self.clock() if now_ns is None else now_ns
        self.status_waiting, self._sent_at_status = False, self.counters.commands_sent
        with self._lock:
            rx, own = self.receiver.counters, replace(self.counters)
            rx0, own0 = self._window_start
            self._window_start = (rx, own)
            newest, published_at, first_at = self._newest, self._last_published_at, self._first_received_at
            last_error = self.receiver.last_error
            latency = self.latency.take_window()
            stalls = (self.gaps.stalls, self.gaps.descheduled)
            stalled, descheduled = (now_ - start for now_, start in zip(stalls, self._stalls_window_start))
            self._stalls_window_start = stalls
        rx_now, own_now = _counts(rx), _counts(own)
        d = {name: value - getattr(rx0, name) for name, value in rx_now.items()}
        o = {name: value - getattr(own0, name) for name, value in own_now.items()}
        timeout = self.config.timeout_ns
        fresh = published_at is not None and now - published_at <= timeout
        waited = first_at is not None and now - first_at > timeout
        rejected = d["bad_fcs"] + d["format_errors"] + d["wrong_com_id"]
        window_error = last_error if rejected + d["duplicates"] + d["out_of_order"] else None
        if d["received"] and not o["published"] and not fresh and waited:
            state = "ERROR"
            message = f"{d['received']} telegrams, none usable for {timeout * 1e-9:g} s" + (
                f": {last_error}" if last_error and rejected else ": samples stale"
            )
        elif o["send_errors"]:
            state, message = "ERROR", self.last_send_error or "command send failed"
        elif o["pcc_fallback"]:
            state, message = "ERROR", f"PCC on its fallback torque in {o['pcc_fallback']} frames (watchdog tripped)"
        elif not fresh:
            state = "STALE"
            message = (
                "no sensor telegram yet"
                if published_at is None
                else f"no sensor telegram for {(now - published_at) * 1e-9:.3f} s"
            )
        else:
            problems = [
                f"{n} {label}"
                for n, label in (
                    (d["lost"], "lost"),
                    (d["duplicates"], "duplicated"),
                    (d["out_of_order"], "reordered"),
                    (d["bad_fcs"], "FCS errors"),
                    (d["format_errors"], "format errors"),
                    (d["wrong_com_id"], "wrong comId"),
                    (o["foreign_address"], "datagrams from another address"),
                    (o["foreign_port"], "datagrams from another port"),
                    (o["stale_samples"], "stale samples"),
                    (o["repeated_sample_index"], "repeated sample indices"),
                    (o["backwards_sample_index"], "backwards sample indices"),
                    (o["non_finite_values"], "non-finite values cleared"),
                    (o["out_of_range_notch"], "out-of-range notches cleared"),
                    (o["superseded"], "superseded samples"),
                    (o["unanswered_samples"], "unanswered samples"),
                    (o["stale_commands"], "stale commands"),
                    (o["pcc_command_missed"], "periods the PCC missed a command"),
                )
                if n
            ]
            p99 = latency["p99"]
            if p99 is not None and p99 * 1e9 > self.config.period_ns:
                problems.append(f"latency p99 {p99 * 1e3:.2f} ms above the PCC period")
            if stalled:
                problems.append(f"{stalled} loop stalls ({descheduled} descheduled by the OS)")
            state = "WARN" if problems else "OK"
            message = ", ".join(problems) if problems else f"{o['published']} samples, none unanswered"
        values = {
            "pcc": self.config.pcc.url,
            "bridge": (self.bound if self.sock else self.config.local).url,
            "state": state,
        }
        values.update({name: str(value) for name, value in (rx_now | own_now).items()})
        values.update(
            {
                "latency_p50_s": _fmt(latency["p50"]),
                "latency_p99_s": _fmt(latency["p99"]),
                "latency_count": str(latency["count"]),
                "sample_age_s": _fmt(None if published_at is None else (now - published_at) * 1e-9),
                "last_error": window_error or "",
            }
        )
        values.update({name: str(value) for name, value in self.gaps_summary().items()})
        pcc_time = 0 if newest is None else newest.stamp_ns + (now - newest.received_ns)
        return LinkStatus(state=state, message=message, values=values, pcc_time_ns=pcc_time)

    def summary(self) -> dict[str, Any]:
        with self._lock:
            return {
                "receiver": asdict(self.receiver.counters),
                **asdict(self.counters),
                "latency_s": Latencies.percentiles(self.latency.total),
                **self.gaps_summary(),
            }

    def gaps_summary(self) -> dict[str, int | float]:
        """The reading loop's stalls since start (LoopGaps)."""
        gaps = self.gaps
        return {
            "loop_stalls": gaps.stalls,
            "loop_stalls_descheduled": gaps.descheduled,
            "loop_stall_max_s": gaps.max_ns * 1e-9,
            "loop_stall_max_cpu_s": gaps.max_cpu_ns * 1e-9,
        }


def _counts(counters: Any) -> dict[str, int]:
    """A counters dataclass as {name: value}: dataclasses.asdict's deep copy costs more than the rest of a status."""
    return {f.name: getattr(counters, f.name) for f in fields(counters)}


_NOT_FRESH_COUNTERS = {
    STALE: "stale_samples",
    REPEATED_INDEX: "repeated_sample_index",
    BACKWARDS_INDEX: "backwards_sample_index",
}
Datagram = tuple[bytes, tuple[str, int], int]
"""(datagram, source address, receive time on the link's clock)."""


def _fmt(value: float | None) -> str:
    return "" if value is None or not math.isfinite(value) else f"{value:.6g}"
