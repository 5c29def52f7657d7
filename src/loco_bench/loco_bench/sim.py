"""Simulator speed and accuracy: our integrator against scipy's RK45 (Dormand-Prince, the seed's solver) and
against the best of scipy's stiff solvers (LSODA, BDF, Radau) at matched accuracy.

All integrate the same model (loco_sim.model.TrainModel) over sec3_8 with the
tractive-effort curve closing the loop once per 1 ms PCC period from each
run's own motor speeds. Each scipy solver restarts at every period (the command
changes there). RK45 runs with rtol 1e-6 / atol 1e-8, tight enough that its own
error is far below the 1e-3 m/s the comparison asks for; it is the reference.

The model is stiff (loco_sim.integrator), so an explicit method is the wrong
yardstick alone. The stiff solvers get the analytic Jacobian (A plus the contact
forces' slip and speed slopes, the one our integrator uses) and run over the first
STIFF_WINDOW_S of the scenario at decreasing tolerances; a solver's figure is its
loosest tolerance whose wheel-velocity deviation from RK45 is at most ours over the
same window (matched accuracy), compared per period. BDF (and LSODA, which switches to it
where the model is stiff) drifts from the reference by ~1e-3 m/s whatever its tolerance:
its numerical damping of the lightly damped torsional modes; Radau does not.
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
STIFF_METHODS = ("LSODA", "BDF", "Radau")
STIFF_RTOLS = (1e-3, 1e-4, 1e-5, 1e-6)
"""Tried loosest first; atol is rtol x 1e-2 (m/s and rad/s states of order 1-100)."""
STIFF_WINDOW_S = 2.0
"""s: the stiff solvers' window (the start of sec3_8, the notch rise and the first slip): each run of each
tolerance costs seconds per simulated second."""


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


def _scipy_solver(model: TrainModel, dt: float, method: str, rtol: float, atol: float, counter: list[int]):
    """advance(x, command, env) by solve_ivp over one period; stiff methods with the analytic Jacobian."""
    integrator = ExponentialIntegrator(model, dt)
    S, V, A, B_F = model.S, model.V, model.A, model.B_F
    n_contacts = S.shape[0]

    def jacobian(env):
        def jac(t, y):
            slope = integrator.evaluate(y, env).slope  # [dF/ds; dF/dv] of each contact
            return A + B_F @ (slope[:n_contacts, None] * S + slope[n_contacts:, None] * V)

        return jac

    def advance(x, command, env):
        gravity = model.gravity_vector(env.rail_angle)
        extra = {} if method == "RK45" else {"jac": jacobian(env)}
        sol = solve_ivp(
            lambda t, y: model.derivative(y, command, env, gravity),
            (0.0, dt),
            x,
            method=method,
            rtol=rtol,
            atol=atol,
            **extra,
        )
        counter[0] += sol.nfev
        return sol.y[:, -1]

    return advance


def _stiff(scenario, model, periods: int, ours: np.ndarray, reference: np.ndarray, ours_wall: float) -> dict:
    """Per stiff method: its loosest tolerance within our deviation from RK45 over the window, per period."""
    target = float(np.abs(ours[:periods, 1:] - reference[:periods, 1:]).max())
    ours_per_period = ours_wall / ours.shape[0]
    results: dict = {"window_s": periods * scenario.dt, "our_deviation_mps": target, "methods": {}}
    for method in STIFF_METHODS:
        tried = []
        for rtol in STIFF_RTOLS:
            evaluations = [0]
            out, wall = _run(
                scenario, model, periods, _scipy_solver(model, scenario.dt, method, rtol, 1e-2 * rtol, evaluations)
            )
            deviation = float(np.abs(out[:, 1:] - reference[:periods, 1:]).max())
            tried.append(
                {
                    "rtol": rtol,
                    "deviation_mps": deviation,
                    "us_per_period": wall / periods * 1e6,
                    "rhs_evaluations": evaluations[0],
                }
            )
            if deviation <= target:
                break
        matched = tried[-1] if tried[-1]["deviation_mps"] <= target else None
        results["methods"][method] = {
            "tried": tried,
            "matched": matched,
            "ours_speedup": None if matched is None else matched["us_per_period"] * 1e-6 / ours_per_period,
        }
    speedups = [r["ours_speedup"] for r in results["methods"].values() if r["ours_speedup"] is not None]
    results["speedup_vs_best_stiff"] = min(speedups) if speedups else None
    return results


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

    counter = [0]
    reference, rk45_wall = _run(
        scenario, model, periods, _scipy_solver(model, scenario.dt, "RK45", RK45_RTOL, RK45_ATOL, counter)
    )
    evaluations = counter[0]
    deviation = np.abs(ours - reference)
    window = min(periods, int(round(STIFF_WINDOW_S / scenario.dt)))
    return {
        "scenario": scenario.name,
        "simulated_s": duration,
        "pcc_rate_hz": scenario.pcc_rate_hz,
        "ours": {
            "method": f"exponential linearly implicit Euler, h = {scenario.dt / substeps * 1e3:g} ms",
            "wall_s": ours_wall,
            "realtime_factor": duration / ours_wall,
            "us_per_period": ours_wall / periods * 1e6,
        },
        "rk45": {
            "method": f"scipy RK45, rtol {RK45_RTOL:g}, atol {RK45_ATOL:g}",
            "wall_s": rk45_wall,
            "realtime_factor": duration / rk45_wall,
            "rhs_evaluations": evaluations,
        },
        "speedup_vs_rk45": rk45_wall / ours_wall,
        "stiff": _stiff(scenario, model, window, ours, reference, ours_wall),
        "max_deviation_mps": {
            "locomotive_velocity": float(deviation[:, 0].max()),
            "wheel_surface_velocities": float(deviation[:, 1:].max()),
        },
    }
