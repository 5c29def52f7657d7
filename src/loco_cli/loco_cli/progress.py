"""A one-line progress bar on a terminal (stderr), silent when not on one."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """Call with (done, total); draws at most 10 times a second, only after `delay_s` of running."""

    def __init__(self, label: str, *, stream=None, delay_s: float = 2.0, width: int = 30):
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.delay_s = delay_s
        self.width = width
        self.start = time.monotonic()
        self._last = 0.0
        self._drawn = False

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.start < self.delay_s or (now - self._last < 0.1 and done < total):
            return
        self._last = now
        share = done / total if total else 1.0
        filled = int(share * self.width)
        rate = done / (now - self.start)
        eta = (total - done) / rate if rate > 0 else 0.0
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {share:4.0%} ETA {eta:4.0f} s")
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
