"""The real-time clock of a PCC stand-in: when it starts (LinkStart) and when each tick is due (TickSchedule).

ROS-free; times are integer nanoseconds of a monotonic clock (perf_counter_ns). Tick k is due
at start + k * period. A tick that comes a whole period or more after its deadline (a stall)
skips the deadlines it missed instead of running them in a burst, keeping the phase.
"""

from __future__ import annotations

from typing import Any

LINK_UP_PERIODS = 10
"""Real time: consecutive lock-step periods answered within a PCC period each before the clock starts."""
LINK_START_TIMEOUT_S = 1.0
"""Real time: the clock starts this long after the first sample even if the link is not up, s."""


class TickSchedule:
    def __init__(self, period_ns: int, start_ns: int):
        if period_ns <= 0:
            raise ValueError(f"period_ns must be positive, got {period_ns}")
        self.period_ns = period_ns
        self.next_ns = start_ns  # when the next tick is due
        self.ticks = 0  # ticks taken
        self.overruns = 0  # stalls that skipped deadlines
        self.skipped = 0  # deadlines those stalls skipped

    def tick(self, now_ns: int) -> int:
        """Take the tick that is due; returns its deadline (the closing time of the period it ends)."""
        behind = (now_ns - self.next_ns) // self.period_ns
        if behind >= 1:
            self.overruns += 1
            self.skipped += behind
            self.next_ns += behind * self.period_ns
        deadline = self.next_ns
        self.next_ns += self.period_ns
        self.ticks += 1
        return deadline


class LinkStart:
    """When a real-time PCC stand-in (the sim node, the PCC emulator) starts its clock.

    Until then it runs in lock-step: each sample goes out once the previous one's command is
    in, with no deadline. The clock starts once LINK_UP_PERIODS samples in a row were each
    answered within a PCC period, as a PCC enables traction once its controller answers in
    time; or, answered or not, `timeout_ns` after the first sample (a graph too slow for the
    rate, a controller that died in the meantime: the watchdog then does its work). The
    graph's start-up costs (every code path's first run, the recorder's first sample of each
    topic) then fall before the clock, not on its deadlines.
    """

    def __init__(self, period_ns: int, timeout_ns: int, periods: int = LINK_UP_PERIODS):
        self.period_ns, self.timeout_ns, self.periods = period_ns, timeout_ns, periods
        self.streak = 0
        self.samples = 0
        self.began_ns: int | None = None
        self.up_ns: int | None = None

    def sent(self, now_ns: int) -> None:
        if self.began_ns is None:
            self.began_ns = now_ns
        self.samples += 1

    def answered(self, latency_ns: int, now_ns: int) -> bool:
        """A command came back `latency_ns` after its sample; True: start the clock now."""
        self.streak = self.streak + 1 if latency_ns <= self.period_ns else 0
        if self.streak >= self.periods:
            self.up_ns = now_ns
            return True
        return False

    def give_up_ns(self) -> int:
        return (self.began_ns or 0) + self.timeout_ns

    def summary(self) -> dict[str, Any]:
        """Lock-step samples before the clock started, how long that took, and whether the link came up."""
        end = self.up_ns
        return {
            "lockstep_samples": self.samples,
            "link_up": end is not None,
            "duration_s": None if end is None or self.began_ns is None else (end - self.began_ns) * 1e-9,
        }
