"""The one PCC loop (loco_pcc.loop) on a scripted port and clock: lock-step, real time, the PCC's clock."""

from __future__ import annotations

from types import SimpleNamespace

from loco_pcc.clock import LINK_UP_PERIODS
from loco_pcc.loop import PccLoop

P = 1_000_000


class Clock:
    def __init__(self) -> None:
        self.now = 0

    def __call__(self) -> int:
        return self.now


class SimulatedPort:
    """A simulated PCC of `periods` samples: records each close's deadline and the commands it got."""

    paced = False

    def __init__(self, periods: int):
        self.periods, self.k = periods, 0
        self.open: int | None = None
        self.closes: list[tuple[int, int | None]] = []  # (closed stamp, deadline)
        self.commands: list[tuple[int, int]] = []  # (stamp, arrival)

    def read_sample(self, deadline_ns):
        if self.open is not None:
            self.closes.append((self.open, deadline_ns))
            self.k += 1
            self.open = None
        if self.k >= self.periods:
            return None
        self.open = self.k * P
        return self.open

    def write_command(self, stamp_ns, torque, mode, fault_flags, now_ns):
        self.commands.append((stamp_ns, now_ns))
        return stamp_ns == self.open


def loop_on(port, clock=None, **options):
    sent, ended = [], []
    loop = PccLoop(
        port,
        lambda sample, timed: sent.append((sample, timed)),
        clock=clock or Clock(),
        end=lambda: ended.append(True),
        period_ns=P,
        **options,
    )
    return loop, sent, ended


def test_lockstep_sends_the_next_sample_once_the_open_one_is_answered():
    port = SimulatedPort(3)
    loop, sent, ended = loop_on(port)
    loop.start()
    assert sent == [(0, False)]
    assert not loop.command(5 * P, [0.0] * 4)  # answers no open sample: nothing moves
    assert loop.command(0, [0.0] * 4) and sent == [(0, False), (P, False)]
    loop.command(P, [0.0] * 4)
    loop.command(2 * P, [0.0] * 4)
    assert port.closes == [(0, None), (P, None), (2 * P, None)]
    assert ended == [True] and not loop.running and loop.finished
    assert not loop.command(2 * P, [0.0] * 4)  # after the end: not taken
    assert loop.due_ns is None and loop.summary() == {"ticks": 0, "tick_overruns": 0, "skipped_ticks": 0}


def test_run_answers_each_sample_in_this_process():
    port = SimulatedPort(4)
    loop, _, ended = loop_on(port)
    loop.run(lambda stamp: SimpleNamespace(stamp_ns=stamp, torque_setpoint=[1.0] * 4, mode=0, fault_flags=0))
    assert [stamp for stamp, _ in port.commands] == [0, P, 2 * P, 3 * P]
    assert len(port.closes) == 4 and ended == [True]


def test_real_time_starts_its_clock_once_the_link_answers_in_time():
    clock, started = Clock(), []
    port = SimulatedPort(100)
    loop, sent, _ = loop_on(port, clock, realtime=True, clock_started=lambda: started.append(clock.now))
    loop.start()
    for k in range(LINK_UP_PERIODS - 1):  # lock-step, each answered within a period
        clock.now += P // 2
        loop.command(k * P, [0.0] * 4)
    assert loop.schedule is None and all(not timed for _, timed in sent) and len(sent) == LINK_UP_PERIODS
    clock.now += P // 2
    loop.command((LINK_UP_PERIODS - 1) * P, [0.0] * 4)  # the tenth: the clock starts, its first tick at once
    assert started == [clock.now] and sent[-1] == (LINK_UP_PERIODS * P, True)
    assert port.closes[-1] == ((LINK_UP_PERIODS - 1) * P, None)
    assert loop.due_ns == clock.now + P and loop.summary()["link_start"]["link_up"]


def test_real_time_closes_a_period_when_its_command_is_in_and_sends_the_next_on_the_tick():
    clock = Clock()
    port = SimulatedPort(100)
    loop, sent, _ = loop_on(port, clock, realtime=True, link_timeout_ns=10 * P)
    loop.start()
    clock.now = 10 * P
    loop.tick()  # no answer: the clock starts at the timeout
    assert port.closes == [(0, 10 * P)] and sent[-1] == (P, True)
    clock.now += P // 3
    loop.command(P, [0.0] * 4)  # closed now, with the coming tick as deadline
    assert port.closes[-1] == (P, 11 * P) and sent[-1] == (P, True)
    clock.now = 11 * P
    loop.tick()
    assert sent[-1] == (2 * P, True)
    clock.now = 12 * P  # sample 2 unanswered: closed at its tick
    loop.tick()
    assert port.closes[-1] == (2 * P, 12 * P) and sent[-1] == (3 * P, True)
    clock.now = 15 * P + 10  # a stall: the lost ticks are skipped
    loop.tick()
    assert port.closes[-1] == (3 * P, 15 * P)
    assert loop.summary()["tick_overruns"] == 1 and loop.summary()["skipped_ticks"] == 2
    assert loop.summary()["link_start"] == {"lockstep_samples": 1, "link_up": False, "duration_s": None}


class Link:
    """A PCC on the other end: samples when they arrived, commands sent when they answer the newest."""

    paced = True

    def __init__(self) -> None:
        self.arrived: list[int] = []
        self.newest: int | None = None
        self.sent: list[int] = []

    def read_sample(self, deadline_ns):
        if not self.arrived:
            return None
        self.newest, self.arrived = self.arrived[-1], []
        return self.newest

    def write_command(self, stamp_ns, torque, mode, fault_flags, now_ns):
        if stamp_ns != self.newest:
            return False
        self.sent.append(stamp_ns)
        return True


def test_on_the_pccs_clock_each_tick_sends_the_newest_sample_that_arrived():
    link = Link()
    loop, sent, _ = loop_on(link)
    loop.start()
    loop.tick()
    assert sent == []
    link.arrived += [0, P]
    loop.tick()
    assert sent == [(P, True)]
    assert not loop.command(0, [0.0] * 4) and loop.command(P, [0.0] * 4) and link.sent == [P]
    loop.stop()
    link.arrived.append(2 * P)
    loop.tick()
    assert sent == [(P, True)] and not loop.command(2 * P, [0.0] * 4)


def test_on_the_pccs_clock_a_thread_can_block_on_the_port():
    link, errors = Link(), []
    loop, sent, _ = loop_on(link, clock=lambda: 0)
    link.arrived.append(7)
    loop.start()
    loop.run_thread(1000, errors.append)
    loop.stop()
    assert sent in ([], [(7, True)]) and errors == []


def test_a_driver_chain_of_an_earlier_start_ends_when_the_loop_starts_again():
    link, calls = Link(), []
    loop, sent, _ = loop_on(link)
    loop.start()
    loop.tick_with(lambda due, fn: calls.append(fn), every_ns=10)
    loop.stop()
    loop.start()  # re-activated before the old chain's next call
    loop.tick_with(lambda due, fn: calls.append(fn), every_ns=10)
    link.arrived.append(P)
    old, new = calls
    old()
    assert sent == [] and len(calls) == 2  # the old chain did nothing and ended
    new()
    assert sent == [(P, True)] and len(calls) == 3
