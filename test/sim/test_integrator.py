"""The exponential integrator against a tight-tolerance reference solution of the same equations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from loco_core import AXLES
from loco_core.params import load_parameters
from loco_core.traction import torque_setpoint
from loco_sim.integrator import ExponentialIntegrator
from loco_sim.model import Environment, TrainModel, q_index, v_index

DT = 1e-3
VELOCITY_TOLERANCE = 1e-3
"""m/s: an eighth of the seed's velocity-estimation accuracy (0.008 m/s, Section 4.8.3), so the
simulator's own error stays well below what the estimator is asked to resolve."""


@pytest.fixture(scope="module")
def model():
    return TrainModel(load_parameters())


def _surface_velocities(model, X):
    rows = [v_index("x_V")] + [v_index(f"{w}{a}") for a in AXLES for w in ("theta_L", "theta_R")]
    V = X[:, rows].copy()
    V[:, 1:] *= model.params.geometry.r
    return V


def _run(model, x0, env, commands, substeps):
    integ = ExponentialIntegrator(model, DT / substeps)
    x, out = x0, []
    for command in commands:
        x = integ.advance(x, command, env, substeps).x
        out.append(x)
    return np.array(out)


@pytest.fixture(scope="module")
def slipping_start(model):
    """0.3 s from rest at notch 2 on low adhesion (all wheelsets slip), and its Radau reference
    (rtol 1e-8) with the same commands held over each 1 ms period."""
    env = Environment(math.radians(1.0), "low")
    x0 = model.initial_state(0.0, env)
    integ = ExponentialIntegrator(model, DT)
    p = model.params
    x, commands = x0, []
    for _ in range(300):
        commands.append(torque_setpoint(2, x[[v_index(f"theta_M{a}") for a in AXLES]], p.traction, p.geometry))
        x = integ.advance(x, commands[-1], env, 1).x
    gravity = model.gravity_vector(env.rail_angle)
    x, ref = x0, []
    for command in commands:
        sol = solve_ivp(
            lambda t, y: model.derivative(y, command, env, gravity), (0.0, DT), x, method="Radau", rtol=1e-8, atol=1e-9
        )
        x = sol.y[:, -1]
        ref.append(x)
    return env, x0, commands, np.array(ref)


def test_slipping_start_matches_radau(model, slipping_start):
    env, x0, commands, ref = slipping_start
    X = _run(model, x0, env, commands, substeps=1)
    deviation = np.abs(_surface_velocities(model, X) - _surface_velocities(model, ref))
    slip = _surface_velocities(model, X)[:, 1:] - X[:, [v_index(f"x_W{a}") for a in AXLES for _ in (0, 1)]]
    assert slip.max() > 0.1  # beyond the peak (v_s,peak = lambda_peak v < 0.01 m/s here): unstable slip
    assert deviation.max() <= VELOCITY_TOLERANCE
    assert deviation[:, 0].max() <= VELOCITY_TOLERANCE / 10  # the locomotive velocity is far closer


def test_error_falls_with_the_step(model, slipping_start):
    """First order in the contact forces' variation: halving h at least nearly halves the error."""
    env, x0, commands, ref = slipping_start
    errors = [
        np.abs(_surface_velocities(model, _run(model, x0, env, commands, n)) - _surface_velocities(model, ref)).max()
        for n in (1, 2, 4)
    ]
    assert errors[0] / errors[1] > 1.8 and errors[1] / errors[2] > 1.8, errors


def test_linear_dynamics_are_exact_no_numerical_damping():
    """With the contact forces switched off, a twisted wheelset rings at its torsional modes; the
    integrator must reproduce expm exactly (no numerical damping of the 61/75/561 Hz modes)."""
    model = TrainModel(load_parameters())
    model.B_F = np.zeros_like(model.B_F)  # wheels on ice: no contact force acts
    env = Environment(0.0, "dry")
    x0 = model.initial_state(0.0, env)
    x0[q_index("theta_L11")] += 1e-4  # twist the left wheel against the gear wheel
    steps = 200
    X = _run(model, x0, env, [np.zeros(4)] * steps, substeps=1)
    b = model.gravity_vector(0.0)
    n = x0.size
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = model.A
    aug[:n, n] = b
    exact = scipy.linalg.expm(aug * DT * steps) @ np.append(x0, 1.0)
    i = v_index("theta_L11")
    np.testing.assert_allclose(X[-1, i], exact[i], rtol=1e-6, atol=1e-9)
    assert abs(X[:, i]).max() > 1e-3  # it does ring (rad/s)
