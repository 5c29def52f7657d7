"""Step-cost benchmark of the estimators (wired to `loco bench`; not a timed test).

Synthetic measurements: a locomotive at 5 m/s under constant torque with
Gaussian sensor noise of Section 4.8.1; the radar refreshes every sample.
Timings use time.perf_counter_ns around each step() call.
"""

from __future__ import annotations

import time

import numpy as np

from loco_core.params import LocoParameters
from loco_core.signals import Measurements

from loco_estimator.full import FullEstimator
from loco_estimator.simplified import SimplifiedEstimator


def synthetic_measurements(params: LocoParameters, n_steps: int, dt: float, seed: int = 0) -> list[Measurements]:
    """Noisy constant-speed samples (encoders exact, radar 0.1 m/s, accel 0.01, pitch 0.01 rad, rate 0.01 rad/s)."""
    rng = np.random.default_rng(seed)
    v = 5.0
    omega = v * params.traction.R / params.geometry.r
    out = []
    for k in range(n_steps):
        stamp = int(round(k * dt * 1e9))
        out.append(Measurements(stamp_ns=stamp, motor_velocity=np.full(4, omega), motor_torque=np.full(4, 2000.0),
                                radar_speed=v + 0.1 * rng.standard_normal(), radar_stamp_ns=stamp,
                                acceleration=0.01 * rng.standard_normal(),
                                pitch=0.0175 + 0.01 * rng.standard_normal(), pitch_rate=0.01 * rng.standard_normal()))
    return out


def _time_steps(estimator, samples: list[Measurements]) -> np.ndarray:
    costs = np.empty(len(samples))
    clock = time.perf_counter_ns
    step = estimator.step
    for i, sample in enumerate(samples):
        t0 = clock()
        step(sample)
        costs[i] = clock() - t0
    return costs / 1e3


def bench_estimators(params: LocoParameters, n_steps: int = 20000, dt: float = 1e-3) -> dict:
    """{"simplified": {...}, "full": {...}} with step cost median/p99/max in microseconds."""
    samples = synthetic_measurements(params, n_steps, dt)
    result = {}
    for name, cls in (("simplified", SimplifiedEstimator), ("full", FullEstimator)):
        t0 = time.perf_counter()
        estimator = cls(params, dt)
        build_s = time.perf_counter() - t0
        costs = _time_steps(estimator, samples)
        result[name] = {"n_steps": n_steps, "dt_s": dt, "step_median_us": float(np.median(costs)),
                        "step_p99_us": float(np.percentile(costs, 99)), "step_max_us": float(np.max(costs)),
                        "construction_s": build_s, "n_states": estimator.n}
    return result
