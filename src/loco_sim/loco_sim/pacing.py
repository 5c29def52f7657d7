"""The real-time tick schedule of a PCC stand-in: fixed deadlines, lost ticks skipped after a stall.

ROS-free; times are integer nanoseconds of a monotonic clock (perf_counter_ns). Tick k is due
at start + k * period. A tick that comes a whole period or more after its deadline (a stall)
skips the deadlines it missed instead of running them in a burst, keeping the phase.
"""

from __future__ import annotations


class TickSchedule:
    def __init__(self, period_ns: int, start_ns: int):
        if period_ns <= 0:
            raise ValueError(f"period_ns must be positive, got {period_ns}")
        self.period_ns = period_ns
        self.next_ns = start_ns      # when the next tick is due
        self.ticks = 0               # ticks taken
        self.overruns = 0            # stalls that skipped deadlines
        self.skipped = 0             # deadlines those stalls skipped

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
