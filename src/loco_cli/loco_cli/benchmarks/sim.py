"""Simulator speed and accuracy: our integrator against scipy's RK45 (Dormand-Prince, the seed's solver).

Both integrate the same model (loco_sim.model.TrainModel) over sec3_8 with the
tractive-effort curve closing the loop once per 1 ms PCC period from each
run's own motor speeds. RK45 restarts at every period (the command changes
there), with rtol 1e-6 / atol 1e-8, tight enough that its own error is far
below the 1e-3 m/s the comparison asks for.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp

from loco_core import AXLES
from loco_core.params import CONFIG_DIR
from loco_core.traction import torque_setpoint
from loco_sim.integrator import ExponentialIntegrator
from loco_sim.model import Environment, TrainModel, v_index
from loco_core.scenario import load_scenario

RK45_RTOL = 1e-6
RK45_ATOL = 1e-8


_VELOCITY_ROWS = np.array([v_index("x_V")] + [v_index(f"{w}{a}") for a in AXLES for w in ("theta_L", "theta_R")])


def _velocities(model: TrainModel, x: np.ndarray) -> np.ndarray:
    v = x[_VELOCITY_ROWS]
    v[1:] *= model.params.geometry.r
    return v


def _run(scenario, model, periods, advance):
    p = model.params
    motors = np.array([v_index(f"theta_M{a}") for a in AXLES])
    x = model.initial_state(scenario.initial_velocity_mps, Environment(scenario.rail_angle_rad, scenario.level_at(0)))
    out = np.empty((periods, 9))
    started = time.perf_counter()
    for k in range(periods):
        t = k * scenario.dt
        env = Environment(scenario.rail_angle_rad, scenario.level_at(t))
        command = torque_setpoint(scenario.notch_at(t), x[motors], p.traction, p.geometry)
        x = advance(x, command, env)
        out[k] = _velocities(model, x)
    return out, time.perf_counter() - started


def run(args) -> dict:
    scenario = load_scenario(CONFIG_DIR / "scenarios" / "sec3_8.yaml")
    duration = args.duration or (1.0 if args.quick else scenario.duration_s)
    periods = int(round(duration / scenario.dt))
    model = TrainModel(scenario.parameters())
    substeps = args.substeps
    integrator = ExponentialIntegrator(model, scenario.dt / substeps)
    # Both runs' compiled kernels are compiled (or loaded from numba's cache) before the clocks start.
    env = Environment(scenario.rail_angle_rad, scenario.level_at(0))
    x0 = model.initial_state(scenario.initial_velocity_mps, env)
    integrator.advance(x0, np.zeros(4), env, substeps)
    model.derivative(x0, np.zeros(4), env)
    ours, ours_wall = _run(scenario, model, periods, lambda x, c, env: integrator.advance(x, c, env, substeps).x)
    evaluations = 0

    def rk45(x, command, env):
        nonlocal evaluations
        gravity = model.gravity_vector(env.rail_angle)
        sol = solve_ivp(lambda t, y: model.derivative(y, command, env, gravity), (0.0, scenario.dt), x,
                        method="RK45", rtol=RK45_RTOL, atol=RK45_ATOL)
        evaluations += sol.nfev
        return sol.y[:, -1]

    reference, rk45_wall = _run(scenario, model, periods, rk45)
    deviation = np.abs(ours - reference)
    return {
        "scenario": scenario.name, "simulated_s": duration, "pcc_rate_hz": scenario.pcc_rate_hz,
        "ours": {"method": f"exponential linearly implicit Euler, h = {scenario.dt / substeps * 1e3:g} ms",
                 "wall_s": ours_wall,
                 "realtime_factor": duration / ours_wall, "us_per_period": ours_wall / periods * 1e6},
        "rk45": {"method": f"scipy RK45, rtol {RK45_RTOL:g}, atol {RK45_ATOL:g}", "wall_s": rk45_wall,
                 "realtime_factor": duration / rk45_wall, "rhs_evaluations": evaluations},
        "speedup_vs_rk45": rk45_wall / ours_wall,
        "max_deviation_mps": {"locomotive_velocity": float(deviation[:, 0].max()),
                              "wheel_surface_velocities": float(deviation[:, 1:].max())},
    }
