"""Compile every per-period kernel into the cache once, before any node or test needs it.

    python -m loco_cli.kernels          # what scripts/setup runs: skipped while the cache is complete

A first compilation of all kernels takes tens of seconds; loading them from the cache
(loco_core.jit) takes well under one. Without this step the first `loco run` on a new
checkout would have its three node processes compile at once, each before its first period.
Building the cores compiles their kernels (each constructor steps once): the simulator, both
estimators and every controller kind.
"""

from __future__ import annotations

import sys
import time

from loco_core.jit import cache_directory

COMPLETE = ".complete"
"""Marker written into the cache directory once every kernel is in it."""


def compile_all() -> float:
    """Build every core once (compiling or loading its kernels); returns the seconds it took."""
    from loco_offline.closed_loop import OfflineLoop
    from loco_core.params import CONFIG_DIR
    from loco_core.scenario import load_scenario
    from loco_estimator.factory import build_estimators
    from loco_slip_control.controller import KINDS, ControllerConfig, make_controller

    started = time.perf_counter()
    scenario = load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml")
    loop = OfflineLoop(scenario)
    build_estimators(scenario, loop.params, kind="both")
    for kind in KINDS:
        make_controller(loop.params, scenario.dt, ControllerConfig(kind=kind))
    return time.perf_counter() - started


def main() -> int:
    marker = cache_directory() / COMPLETE
    if marker.exists():
        print(f"kernels: cached ({marker.parent})")
        return 0
    print("kernels: compiling the per-period kernels and peak tables (about a minute the first time)...", flush=True)
    seconds = compile_all()
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.write_text("")
    print(f"kernels: compiled in {seconds:.0f} s ({marker.parent})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
