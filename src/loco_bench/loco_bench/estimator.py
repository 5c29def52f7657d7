"""Estimator step cost over a full scenario's measurement stream (sec4_8), median and p99 per estimator."""

from __future__ import annotations

import time

import numpy as np

from loco_core.params import CONFIG_DIR
from loco_core.traction import torque_setpoint
from loco_estimator.full import FullEstimator
from loco_estimator.simplified import SimplifiedEstimator
from loco_core.scenario import load_scenario
from loco_sim.simulator import Simulator


def _measurements(scenario, periods):
    sim = Simulator(scenario)
    p = sim.params
    samples = []
    for _ in range(periods):
        m = sim.measure()
        samples.append(m)
        sim.step(torque_setpoint(sim.notch(), m.motor_velocity, p.traction, p.geometry))
    return samples, p


def _costs(estimator, samples) -> np.ndarray:
    clock = time.perf_counter_ns
    step = estimator.step
    costs = np.empty(len(samples))
    for i, sample in enumerate(samples):
        t0 = clock()
        step(sample)
        costs[i] = clock() - t0
    return costs * 1e-3


def run(args) -> dict:
    scenario = load_scenario(CONFIG_DIR / "scenarios" / "sec4_8.yaml")
    duration = args.duration or (1.0 if args.quick else scenario.duration_s)
    samples, params = _measurements(scenario, int(round(duration / scenario.dt)))
    result = {"scenario": scenario.name, "steps": len(samples)}
    for name, cls in (("simplified", SimplifiedEstimator), ("full", FullEstimator)):
        t0 = time.perf_counter()
        estimator = cls(params, scenario.dt)
        construction = time.perf_counter() - t0
        costs = _costs(estimator, samples)
        result[name] = {
            "step_median_us": float(np.median(costs)),
            "step_p99_us": float(np.percentile(costs, 99)),
            "step_max_us": float(costs.max()),
            "construction_s": construction,
            "max_pcc_rate_hz_at_median": 1e6 / float(np.median(costs)),
        }
    return result
