"""The one PCC loop, ROS-free: a PCC port driven on a lock-step or real-time clock.

A **port** (`PccPort`) is one side of the PCC: `read_sample()` gives the next sensor sample,
`write_command()` takes the controller's answer to it. Two implement it:
- `loco_sim.port.SimPort`: the simulator (or a recorded run) behind the PCC supervisor
  (loco_sim.pcc); under the offline loop, the sim node and the PCC emulator;
- `loco_pcc_bridge.link.TrdpPort`: TRDP-format telegrams to and from a PCC; under the bridge node.

The **loop** (`PccLoop`) hands each sample to `send` and each command to the port; its clock
decides when the next sample is read:
- **lock-step**: as soon as the open sample's command is in, with no deadline (`run()` with
  the controller in this process, `command()` with one that answers from outside);
- **real time on its own clock** (a simulated PCC, `paced = False`): lock-step until the link
  is up (clock.LinkStart), then a tick every period (clock.TickSchedule). Tick k closes period
  k-1 with the commands that arrived by it and sends sample k. The period closes as soon as
  its command is in (one command per sample: nothing that could still arrive before the tick
  would change the outcome), so at the tick the sample, prepared in the slack, only goes out;
- **real time on the PCC's clock** (`paced = True`: a PCC sends samples on its own ticks):
  each `tick()` sends the newest sample that arrived; `run_thread()` does the same from a
  thread that blocks on the port.

Its driver (a node's timers or its process's loop, the emulator's wait on its socket) calls
`tick()` at `due_ns` (own clock) or as often as it polls (PCC's clock), or hands the loop its
`call_at` (`tick_with`); it calls `command()` for each command and `stop()` at the end. Times:
integer ns of perf_counter_ns.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable, Generic, Protocol, Sequence, TypeVar

from loco_pcc.clock import LINK_START_TIMEOUT_S, LinkStart, TickSchedule

S = TypeVar("S")
S_co = TypeVar("S_co", covariant=True)


class PccPort(Protocol[S_co]):
    paced: bool
    """True: samples come on the PCC's own clock (a link); False: the loop's clock makes them (a simulation)."""

    def read_sample(self, deadline_ns: int | None) -> S_co | None:
        """The next sample, None if there is none. A simulated PCC closes the open period first (commands that
        arrived after `deadline_ns` are late; None: no deadline) and has none at the end of the run; a link
        returns the newest fresh sample that arrived, waiting for one until `deadline_ns` at most."""

    def write_command(self, stamp_ns: int, torque: Sequence[float], mode: int, fault_flags: int, now_ns: int) -> bool:
        """A command, arrived at `now_ns`; True when it answers the open sample (a link: and was sent)."""


class PccLoop(Generic[S]):
    def __init__(
        self,
        port: PccPort[S],
        send: Callable[[Any, bool], None] | None = None,
        *,
        realtime: bool = False,
        period_ns: int = 0,
        link_timeout_ns: int = int(LINK_START_TIMEOUT_S * 1e9),
        prepare: Callable[[S], Any] | None = None,
        end: Callable[[], None] | None = None,
        clock_started: Callable[[], None] | None = None,
        clock: Callable[[], int] = time.perf_counter_ns,
    ):
        """`send(sample, timed)` (timed: its latency counts; not before the clock starts), after `prepare(sample)`
        made it ready when it was read; `end()` once a simulated PCC has no more samples; `clock_started()`
        right after the first tick on the loop's own clock."""
        self.port, self.prepare, self.end, self.clock = port, prepare, end, clock
        self.send: Callable[[Any, bool], None] = send if send is not None else _in_process_only
        self.clock_started = clock_started
        self.paced = port.paced
        self.link = LinkStart(period_ns, link_timeout_ns) if realtime and not self.paced else None
        self.schedule: TickSchedule | None = None
        self.running = self.finished = False
        self._prepared: Any = None
        self._sent_ns = 0
        self._starts = 0
        self._reading = threading.Lock()
        self._thread: threading.Thread | None = None

    @property
    def due_ns(self) -> int | None:
        """When tick() is due next on the loop's own clock (None: lock-step, or the PCC's clock)."""
        if self.schedule is not None:
            return self.schedule.next_ns
        return self.link.give_up_ns() if self.link is not None and self.running else None

    # ------------------------------------------------------------ driving
    def start(self) -> None:
        """Take samples from now on; a simulated PCC sends its first (lock-step, untimed)."""
        self.running, self.finished = True, False
        self._starts += 1
        if not self.paced:
            self._untimed()

    def run(self, answer: Callable[[S], Any]) -> None:
        """Lock-step with the controller in this process, to the end: `answer(sample)` is the sample's command
        (stamp_ns, torque_setpoint, mode, fault_flags)."""
        read, write = self.port.read_sample, self.port.write_command
        self.running = True
        sample = read(None)
        while sample is not None:
            c = answer(sample)
            write(c.stamp_ns, c.torque_setpoint, c.mode, c.fault_flags, c.stamp_ns)
            sample = read(None)
        self._finish()

    def command(
        self, stamp_ns: int, torque: Sequence[float], mode: int = 0, fault_flags: int = 0, arrival_ns: int | None = None
    ) -> bool:
        """A command from the controller side (arrived now, or at `arrival_ns`); True when the port took it
        as the answer to the open sample. Lock-step then moves on at once; real time closes the period."""
        if not self.running:
            return False
        now = self.clock() if arrival_ns is None else arrival_ns
        answered = self.port.write_command(stamp_ns, torque, mode, fault_flags, now)
        if not answered or self.paced:
            return answered
        schedule = self.schedule
        if schedule is not None:
            if self._prepared is None:
                self._prepared = self._read(schedule.next_ns)
        elif self.link is not None and self.link.answered(now - self._sent_ns, now):
            self._prepared = self._read(None)
            self._start_clock(self.link)
        else:
            self._untimed()
        return True

    def tick(self) -> None:
        """The driver's clock: own clock, the due tick (starting the clock if the link start timed out);
        the PCC's clock, the newest sample that arrived."""
        if self.paced:
            with self._reading:  # stop() from another thread waits for a read under way
                if self.running:
                    sample = self.port.read_sample(None)
                    if sample is not None:
                        self.send(sample, True)
        elif self.running:
            if self.schedule is not None:
                self._tick(self.schedule, self.clock())
            elif self.link is not None:
                self._start_clock(self.link)

    def tick_with(self, call_at: Callable[[int, Callable[[], None]], None], every_ns: int = 0) -> None:
        """Ticks from a driver that calls a function at a given time (a process loop's call_at), while running:
        own clock, each at due_ns; PCC's clock, the first now and then every_ns after the last."""
        started = self._starts

        def again() -> None:  # a chain of an earlier start() ends, even if the loop runs again
            if self._starts == started:
                self.tick()
                if self.running:
                    call_at(self._next_due(every_ns), again)

        call_at(self._next_due(every_ns), again)

    def run_thread(self, wait_ns: int, on_error: Callable[[Exception], None]) -> None:
        """The PCC's clock: a thread blocks on the port (at most wait_ns a read) and sends each sample, to stop()."""
        self._thread = threading.Thread(
            target=self._receive, args=(wait_ns, on_error), name="pcc-port-read", daemon=True
        )
        self._thread.start()

    def stop(self) -> None:
        """No more samples or commands; waits for the read thread and for a read under way in another thread."""
        self.running = False
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._reading:
            pass

    def summary(self) -> dict[str, Any]:
        """Ticks taken, stalls that skipped ticks and the ticks skipped; real time on its own clock, the link start."""
        schedule = self.schedule
        ticks = (
            {"ticks": schedule.ticks, "tick_overruns": schedule.overruns, "skipped_ticks": schedule.skipped}
            if schedule is not None
            else {"ticks": 0, "tick_overruns": 0, "skipped_ticks": 0}
        )
        return {**ticks, **({"link_start": self.link.summary()} if self.link is not None else {})}

    # ------------------------------------------------------------ inside
    def _next_due(self, every_ns: int) -> int:
        if self.paced or self.schedule is None:
            return self.clock() + every_ns
        return self.schedule.next_ns

    def _start_clock(self, link: LinkStart) -> None:
        now = self.clock()
        self.schedule = TickSchedule(link.period_ns, now)
        self._tick(self.schedule, now)
        if self.clock_started is not None:
            self.clock_started()

    def _tick(self, schedule: TickSchedule, now: int) -> None:
        deadline = schedule.tick(now)  # lost ticks skipped, not run in a burst
        out, self._prepared = self._prepared, None
        if out is None and not self.finished:
            out = self._read(deadline)
        if out is not None:
            self.send(out, True)

    def _untimed(self) -> None:
        """Lock-step (and real time before the clock starts): the next sample out now, with no deadline."""
        out = self._read(None)
        if out is not None:
            if self.link is not None:
                self._sent_ns = now = self.clock()
                self.link.sent(now)
            self.send(out, False)

    def _read(self, deadline_ns: int | None) -> Any:
        sample = self.port.read_sample(deadline_ns)
        if sample is None:
            self._finish()
            return None
        return sample if self.prepare is None else self.prepare(sample)

    def _finish(self) -> None:
        self.running, self.finished = False, True
        if self.end is not None:
            self.end()

    def _receive(self, wait_ns: int, on_error: Callable[[Exception], None]) -> None:
        port, send, clock = self.port, self.send, self.clock
        while self.running:
            try:
                sample = port.read_sample(clock() + wait_ns)
                if sample is not None and self.running:
                    send(sample, True)
            except Exception as error:  # the thread must not die silently
                if self.running:
                    on_error(error)
                return


def _in_process_only(out: Any, timed: bool) -> None:
    raise RuntimeError("a loop made without `send` runs lock-step in this process only (PccLoop.run)")
