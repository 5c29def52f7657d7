"""Process settings for a loop at the PCC rate, with or without ROS (the graph's processes, the PCC emulator).

- `precise_timeouts()`: timer slack 1 ns, so timed waits wake when asked;
- `freeze_startup_heap()`: once start-up is done, the cyclic garbage collector leaves what
  start-up made alone and collects only young objects;
- `collector_paused()`: no cyclic collection at all while an in-process loop runs (the offline run).
All measured in docs/benchmarks.md ("What in-process delivery and the loop changes gained").
"""

from __future__ import annotations

import gc
from contextlib import contextmanager
from typing import Iterator

PR_SET_TIMERSLACK = 29
YOUNG_GC_OBJECTS = 100_000
OLD_GC_NEVER = 1_000_000_000


def precise_timeouts() -> None:
    """Timer slack 1 ns for this thread and the threads it starts (Linux prctl PR_SET_TIMERSLACK).

    The default 50 µs slack is added to every timed wait: rclpy's spin_once(timeout_sec=0)
    then costs about 65 µs instead of 12 µs, and a 1 ms timer wakes up to 50 µs late. Call it
    before starting threads (rclpy.init), so that they inherit it. Elsewhere than Linux it
    does nothing.
    """
    try:
        import ctypes

        ctypes.CDLL(None).prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def freeze_startup_heap() -> None:
    """gc.freeze() once the process is built, before its loop starts; then only young objects are collected.

    Moves what start-up allocated (imports, cores, reference tables) out of the cyclic
    collector's reach. The loop itself makes no reference cycles (its objects are freed by
    reference counting), yet the collector's older generations scan everything that lives a
    while (samples waiting for their frame): 1 to 40 ms pauses, each a lost 1 kHz period. So
    only the youngest generation is collected, after YOUNG_GC_OBJECTS net allocations, which a
    cycle-free loop does not reach.
    """
    gc.freeze()
    gc.set_threshold(YOUNG_GC_OBJECTS, OLD_GC_NEVER, OLD_GC_NEVER)


@contextmanager
def collector_paused() -> Iterator[None]:
    """The cyclic garbage collector off inside the block, as it was after it.

    For a loop that keeps what it makes (the offline run's Recording, five objects a period)
    and makes no reference cycles, so reference counting frees all its garbage: the collector
    would only scan the growing recording and start-up's heap again and again (what that cost:
    docs/benchmarks.md, "With the collector paused offline"). test_closed_loop checks that the
    run leaves no cycles.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()
