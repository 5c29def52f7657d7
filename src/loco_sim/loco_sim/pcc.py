"""The PCC's own behaviour around the torque command, ROS-free: validation, watchdog, fallback, deadlines.

A power converter cubicle applies the torque setpoints of the slip controller only when they
are fit to apply, and falls back to a safe torque when they stop. The sim node, the offline
loop and the PCC emulator all put their commands through this one supervisor, so a fault
injected offline behaves as in the graph.

Per period k (sample stamped t_k, command held over [t_k, t_k+1)):
- `sample_sent(t_k, now)` when the sample goes out (for the latency);
- `receive(stamp, torque, now)` for each command that arrives; the newest one per stamp is kept;
- `close_period(t_k, deadline)` decides the torque for period k:
  - a command is **valid** when it answers t_k, arrived by the deadline (real time; lock-step
    passes no deadline), and has 4 finite, non-negative values within the tractive-effort
    ceiling (T_Mmax at notch 8, (2.3));
  - a valid command is applied as it is;
  - otherwise the last valid torque is held, and after `watchdog_periods` consecutive
    periods without a valid command the **fallback** applies: a linear ramp from the torque
    applied when it began to zero over `fallback_ramp_s`;
  - the first valid command ends the fallback (**resume**).
A real-time stand-in starts its clock once the link is up (loco_pcc.clock.LinkStart).
Times are integer nanoseconds (perf_counter_ns in real time, sample stamps in lock-step).
"""

from __future__ import annotations

import math
from array import array
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from loco_core.params import LocoParameters
from loco_core.traction import max_motor_torque

DEFAULT_WATCHDOG_PERIODS = 10
"""Consecutive periods without a valid command before the fallback applies (10 ms at 1 kHz)."""
DEFAULT_FALLBACK_RAMP_S = 0.5
"""Fallback: time to ramp from the last applied torque to zero, s."""
CEILING_TOLERANCE = 1e-9
"""Relative slack on the ceiling: a controller that clips at T_Mmax may land an ulp above it."""


@dataclass(frozen=True)
class PccConfig:
    period_ns: int
    torque_ceiling_Nm: float
    watchdog_periods: int = DEFAULT_WATCHDOG_PERIODS
    fallback_ramp_s: float = DEFAULT_FALLBACK_RAMP_S
    latency_keep: int = 2000
    """Send times of this many recent samples are kept to match late commands for the latency."""

    def __post_init__(self) -> None:
        if self.period_ns <= 0:
            raise ValueError(f"period_ns must be positive, got {self.period_ns}")
        if not self.torque_ceiling_Nm > 0.0:
            raise ValueError(f"torque_ceiling_Nm must be positive, got {self.torque_ceiling_Nm}")
        if self.watchdog_periods < 1:
            raise ValueError(f"watchdog_periods must be at least 1, got {self.watchdog_periods}")
        if not self.fallback_ramp_s >= 0.0:
            raise ValueError(f"fallback_ramp_s must be >= 0, got {self.fallback_ramp_s}")

    @classmethod
    def for_train(cls, params: LocoParameters, pcc_rate_hz: float, **policy: Any) -> "PccConfig":
        return cls(
            period_ns=int(round(1e9 / pcc_rate_hz)),
            torque_ceiling_Nm=max_motor_torque(params.traction, params.geometry),
            **policy,
        )


@dataclass(slots=True)
class PeriodOutcome:
    """What the PCC applies over one period, and why."""

    torque: np.ndarray
    fallback: bool
    valid_command: bool  # this period's command was valid and on time
    entered_fallback: bool = False
    resumed: bool = False


@dataclass
class PccCounters:
    periods: int = 0
    deadline_misses: int = 0  # periods whose command was missing or late
    invalid_commands: int = 0  # periods whose command was on time but not fit to apply
    stale_commands: int = 0  # commands that answered an older sample than the newest received
    fallback_periods: int = 0
    fallback_entries: int = 0
    latencies_ns: array[int] = field(default_factory=lambda: array("q"))  # compact: 8 bytes a period


def command_problem(torque: Any, ceiling_Nm: float) -> str | None:
    """Why a torque setpoint may not be applied (None: it may): shape, finiteness, sign, ceiling.

    Plain float comparisons rather than numpy reductions: this runs twice per PCC period.
    """
    try:
        if isinstance(torque, np.ndarray) and torque.ndim == 1 and torque.dtype == np.float64:
            values = torque.tolist()  # floats at once, rather than one numpy scalar at a time
        else:
            values = [float(v) for v in torque]
    except (TypeError, ValueError):
        return f"expected 4 setpoints, got {torque!r}"
    if len(values) != 4:
        return f"expected 4 setpoints, got shape ({len(values)},)"
    limit = ceiling_Nm * (1.0 + CEILING_TOLERANCE)
    for v in values:
        if not 0.0 <= v <= limit:  # False for NaN too
            if not math.isfinite(v):
                return "non-finite setpoint"
            if v < 0.0:
                return "negative setpoint"
            return f"setpoint above the tractive-effort ceiling {ceiling_Nm:.1f} N m"
    return None


class PccSupervisor:
    def __init__(self, config: PccConfig):
        self.config = config
        self.counters = PccCounters()
        self.fallback = False
        self.misses_in_row = 0
        self.last_valid = np.zeros(4)
        self.last_applied = np.zeros(4)
        self._fallback_from = np.zeros(4)
        self._fallback_started = 0
        self._command: tuple[int, np.ndarray, int] | None = None  # (stamp, torque, arrival)
        self._sent: OrderedDict[int, int] = OrderedDict()

    # ------------------------------------------------------------ inputs
    def sample_sent(self, stamp_ns: int, now_ns: int) -> None:
        self._sent[stamp_ns] = now_ns
        while len(self._sent) > self.config.latency_keep:
            self._sent.popitem(last=False)

    def receive(self, stamp_ns: int, torque: ArrayLike, now_ns: int) -> bool:
        """Take a command; False when it is stale (answers an older sample than one already received)."""
        sent = self._sent.pop(stamp_ns, None)
        if sent is not None:
            self.counters.latencies_ns.append(now_ns - sent)
        if self._command is not None and stamp_ns < self._command[0]:
            self.counters.stale_commands += 1
            return False
        self._command = (stamp_ns, np.array(torque, dtype=float), now_ns)
        return True

    # ------------------------------------------------------------ decision
    def close_period(self, stamp_ns: int, deadline_ns: int | None = None) -> PeriodOutcome:
        """The torque for the period of sample `stamp_ns` (deadline None: lock-step, no deadline)."""
        counters = self.counters
        counters.periods += 1
        command = self._command
        on_time = command is not None and command[0] == stamp_ns and (deadline_ns is None or command[2] <= deadline_ns)
        valid = on_time and command is not None and command_problem(command[1], self.config.torque_ceiling_Nm) is None
        if not on_time:
            counters.deadline_misses += 1
        elif not valid:
            counters.invalid_commands += 1
        was_fallback = self.fallback
        if valid:
            assert command is not None  # valid: on time, so there is a command
            self.misses_in_row = 0
            self.fallback = False
            torque = command[1].copy()
            self.last_valid = torque
        else:
            self.misses_in_row += 1
            if not self.fallback and self.misses_in_row >= self.config.watchdog_periods:
                self.fallback = True
                self._fallback_from = self.last_applied.copy()
                self._fallback_started = counters.periods
                counters.fallback_entries += 1
            torque = self._ramp() if self.fallback else self.last_valid.copy()
        if self.fallback:
            counters.fallback_periods += 1
        self.last_applied = torque
        return PeriodOutcome(
            torque=torque,
            fallback=self.fallback,
            valid_command=valid,
            entered_fallback=self.fallback and not was_fallback,
            resumed=was_fallback and not self.fallback,
        )

    def _ramp(self) -> np.ndarray:
        elapsed_s = (self.counters.periods - self._fallback_started + 1) * self.config.period_ns * 1e-9
        ramp = self.config.fallback_ramp_s
        scale = 0.0 if ramp <= 0.0 else max(0.0, 1.0 - elapsed_s / ramp)
        return self._fallback_from * scale

    # ------------------------------------------------------------ reporting
    def status_fields(self) -> dict[str, Any]:
        """The fields of a sim/status message (loco_core.messages.sim_status_msg) now."""
        return {
            "period": self.counters.periods,
            "deadline_misses": self.counters.deadline_misses,
            "last_latency_s": self.last_latency_s,
            "fallback_active": self.fallback,
        }

    def summary(self) -> dict[str, Any]:
        c = self.counters
        lat = np.array(c.latencies_ns, dtype=float) * 1e-9

        def pct(q: float) -> float | None:
            return float(np.percentile(lat, q)) if lat.size else None

        return {
            "periods": c.periods,
            "deadline_misses": c.deadline_misses,
            "invalid_commands": c.invalid_commands,
            "stale_commands": c.stale_commands,
            "fallback_periods": c.fallback_periods,
            "fallback_entries": c.fallback_entries,
            "latency_s": {
                "p50": pct(50),
                "p99": pct(99),
                "max": float(lat.max()) if lat.size else None,
                "count": int(lat.size),
            },
        }

    @property
    def last_latency_s(self) -> float:
        lat = self.counters.latencies_ns
        return lat[-1] * 1e-9 if lat else math.nan
