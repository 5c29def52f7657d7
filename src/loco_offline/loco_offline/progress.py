"""A live status line on a terminal (stderr), silent when stderr is not one (a pipe, a file, CI).

The line is plain text redrawn in place: a carriage return, the text clipped to the terminal's
width, and an erase-to-end-of-line; at most 10 times a second, and only after `delay_s` of
running so that a short command does not flash one. On close it stays as the final state, with
a newline. The owners of the figures (OfflineStatus, SweepStatus, loco_launch.live.GraphStatus)
build the text only when a line is due.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, TextIO

if TYPE_CHECKING:
    from loco_offline.closed_loop import OfflineLoop

ERASE_TO_END = "\x1b[K"


class StatusLine:
    def __init__(self, *, stream: TextIO | None = None, delay_s: float = 0.5, interval_s: float = 0.1):
        self.stream = stream or sys.stderr
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.delay_s, self.interval_s = delay_s, interval_s
        self.start = time.monotonic()
        self._last = -1.0e9
        self.drawn = False

    def due(self, now: float | None = None) -> bool:
        """Whether a line would be drawn now (callers build the text only then)."""
        if not self.enabled:
            return False
        now = time.monotonic() if now is None else now
        return now - self.start >= self.delay_s and now - self._last >= self.interval_s

    def show(self, text: str) -> None:
        if not self.enabled:
            return
        self._last = time.monotonic()
        self.stream.write("\r" + text[: max(self._width() - 1, 10)] + ERASE_TO_END)
        self.stream.flush()
        self.drawn = True

    def _width(self) -> int:
        """The columns of the line's own terminal (stderr's, not stdout's, which may be a pipe)."""
        try:
            return os.get_terminal_size(self.stream.fileno()).columns or 100
        except (AttributeError, OSError, ValueError):
            return shutil.get_terminal_size((100, 24)).columns

    def close(self, final: str | None = None) -> None:
        """Leave the last state on its line (`final` if given); nothing if no line was drawn."""
        if not self.drawn:
            return
        if final is not None:
            self.show(final)
        self.stream.write("\n")
        self.stream.flush()
        self.drawn = False


def slip_text(slip_ratio: Iterable[float]) -> str:
    """The worst axle's slip ratio, in per cent, and the axle."""
    from loco_core import AXLES

    values = [abs(float(x)) for x in slip_ratio]
    worst = max(range(len(values)), key=values.__getitem__)
    return f"slip {100.0 * values[worst]:.1f} % ({AXLES[worst]})"


def rate_text(count: float, seconds: float, unit: str) -> str:
    return f"{count / seconds:,.0f} {unit}/s".replace(",", " ") if seconds > 0 else f"- {unit}/s"


class OfflineStatus:
    """The status of an OfflineLoop, as its `run(progress)` callback.

    The loop calls `progress(period, total)` after each period; between periods the callback may
    read the loop's `sim` (time, ground truth) and `pcc` (the supervisor's counters). Each call
    costs a bit test except every 64th period, which looks at the clock.
    """

    CHECK_EVERY = 64

    def __init__(self, loop: OfflineLoop, label: str, *, line: StatusLine | None = None):
        self.loop, self.label = loop, label
        self.line = line or StatusLine()

    def __call__(self, period: int, total: int) -> None:
        if period % self.CHECK_EVERY and period != total:
            return
        if period == total and self.line.drawn:
            self.line.show(self.text(period, total))  # the final state, whatever the interval
        elif self.line.due():
            self.line.show(self.text(period, total))

    def text(self, period: int, total: int) -> str:
        loop = self.loop
        dt = loop.scenario.dt
        counters = loop.pcc.counters
        truth = loop.sim.truth()
        return (
            f"{self.label} {period * dt:.1f}/{total * dt:.1f} s | "
            f"{rate_text(period, time.monotonic() - self.line.start, 'periods')} | "
            f"misses {counters.deadline_misses} | fallback {counters.fallback_periods} | "
            f"{truth.velocity:.2f} m/s | {slip_text(truth.slip_ratio)}"
        )

    def close(self) -> None:
        self.line.close()


class SweepStatus:
    """The status of a sweep, as run_sweep's `progress(done, total)` callback (once per finished case).

    Failures and the worst figures so far come from the lines the engine appended to
    DIR/results.jsonl since the last call (the record of the case just finished among them).
    """

    BAR = 20

    def __init__(self, label: str, results: Path, *, line: StatusLine | None = None):
        self.label, self.results = label, Path(results)
        self.line = line or StatusLine(delay_s=0.0)
        self._offset = self.results.stat().st_size if self.results.exists() else 0
        self.failed = 0
        self.worst_suppression_s: float | None = None
        self.worst_slip_mps: float | None = None
        self._text = ""

    def _read_new(self) -> None:
        if not self.results.exists():
            return
        with open(self.results, "rb") as handle:
            handle.seek(self._offset)
            data = handle.read()
        whole = data[: data.rfind(b"\n") + 1]  # a line still being written is read next time
        self._offset += len(whole)
        for raw in whole.splitlines():
            try:
                record = json.loads(raw)
            except json.JSONDecodeError:
                continue
            self._account(record)

    def _account(self, record: dict[str, Any]) -> None:
        if record.get("status") != "ok":
            self.failed += 1
            return
        metrics = record.get("metrics") or {}
        for name, attr in (
            ("max_suppression_s", "worst_suppression_s"),
            ("max_slip_velocity_all_mps", "worst_slip_mps"),
        ):
            value = metrics.get(name)
            if isinstance(value, (int, float)):
                current = getattr(self, attr)
                setattr(self, attr, value if current is None else max(current, value))

    def __call__(self, done: int, total: int) -> None:
        self._read_new()
        elapsed = time.monotonic() - self.line.start
        rate = done / elapsed if elapsed > 0 else 0.0
        eta = (total - done) / rate if rate > 0 else 0.0
        filled = int(self.BAR * done / total) if total else self.BAR
        worst = []
        if self.worst_suppression_s is not None:
            worst.append(f"suppression {self.worst_suppression_s:.2f} s")
        if self.worst_slip_mps is not None:
            worst.append(f"slip velocity {self.worst_slip_mps:.2f} m/s")
        self._text = (
            f"{self.label} [{'#' * filled}{'.' * (self.BAR - filled)}] {done}/{total} cases, "
            f"{60.0 * rate:.1f} cases/min, {self.failed} failed, ETA {eta:.0f} s"
            + (f"; worst so far: {', '.join(worst)}" if worst else "")
        )
        if self.line.due() or done == total:
            self.line.show(self._text)

    def close(self) -> None:
        self.line.close(self._text or None)
