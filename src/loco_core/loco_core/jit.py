"""Compiled per-period kernels: the one decorator every core's hot loop uses.

    from loco_core.jit import kernel

    @kernel
    def step(x, ...): ...

`kernel` is numba's njit with the project's choices:
 * cache=True: the machine code is written beside the source (__pycache__) the first time and
   loaded from there afterwards, so a node, a test or a sweep worker compiles nothing it has
   compiled before; NUMBA_CACHE_DIR moves the cache (a read-only checkout).
 * error_model="numpy": a division by zero gives inf/nan as in numpy, not an exception (the
   callers check finiteness where it matters, as they did with numpy).
 * no fastmath: the compiled code keeps IEEE semantics (NaN checks work, results reproducible).
A kernel is the only implementation of what it computes: Python callers (tests, analysis,
array APIs) call the same compiled function. Each core calls its kernels once in its
constructor, so compilation or the cache load happens before the PCC loop starts.
"""

from __future__ import annotations

import numba

kernel = numba.njit(cache=True, nogil=True, error_model="numpy")
"""Decorator: compile a function with the project's numba options (see module docstring)."""
