"""Cost of one controller `step` on synthetic estimates (`loco bench control`, `loco bench realtime`)."""

from __future__ import annotations

import time

import numpy as np

from loco_core.params import LocoParameters
from loco_core.signals import Estimate
from loco_slip_control.controller import KINDS, ControllerConfig, make_controller
from loco_slip_control.reference import ReferenceTables, build_reference_tables, static_wheel_load


def bench_controller(
    params: LocoParameters,
    n_steps: int = 20000,
    *,
    dt: float = 1e-3,
    kinds: tuple[str, ...] = KINDS,
    seed: int = 0,
    tables: ReferenceTables | None = None,
) -> dict:
    """Median and p99 of one step (microseconds) per controller kind, notch 8, 10 m/s.

    The synthetic rear slip ratio sweeps through the low-adhesion peak so that
    the PI alternates between its gain sets and saturation, Algorithm 1 moves
    levels, and the motor speeds carry 0.01 rad/s noise (seeded).
    """
    rng = np.random.default_rng(seed)
    tables = tables or build_reference_tables(params)
    q0 = static_wheel_load(params)
    v = 10.0
    omega0 = v * params.traction.R / params.geometry.r
    t = np.arange(n_steps) * dt
    lam22 = 0.027 * (1.0 + 0.5 * np.sin(2 * np.pi * 0.5 * t))
    results = {}
    for kind in kinds:
        ctrl = make_controller(params, dt, ControllerConfig(kind=kind), tables=tables)
        costs = np.empty(n_steps)
        noise = rng.normal(0.0, 0.01, (n_steps, 4))
        for k in range(n_steps):
            lam = np.array([0.01, 0.01, 0.01, lam22[k]])
            estimate = Estimate(
                stamp_ns=int(round(t[k] * 1e9)),
                velocity=v,
                acceleration=0.3,
                adhesion_force=0.056 * 2 * q0 * np.ones(4),
                normal_force=2 * q0 * np.ones(4),
                adhesion_coefficient=np.full(4, 0.056),
                slip_ratio=lam,
                wheel_surface_velocity=v * (1.0 + lam),
            )
            omega = omega0 * (1.0 + lam) + noise[k]
            start = time.perf_counter_ns()
            ctrl.step(estimate, omega, np.zeros(4), 8)
            costs[k] = (time.perf_counter_ns() - start) * 1e-3
        results[kind] = {
            "step_median_us": float(np.median(costs)),
            "step_p99_us": float(np.percentile(costs, 99)),
            "n_steps": int(n_steps),
        }
    return results
