"""Kind 'mpc' (mpc.py): the reduced model, the LQ solution it equals while no bound is active, the QP
solver against scipy, bounds and rate limits, and the controller-level fallback."""

import math

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from loco_core.errors import ConfigError
from loco_core.signals import FAULT_INPUT_NAN, MODE_FALLBACK, Estimate
from loco_core.traction import max_motor_torque, torque_setpoint
from loco_slip_control import mpc, smc
from loco_slip_control.controller import ControllerConfig, MPCSettings, controller_config, make_controller
from loco_slip_control.plant import V_SMAX, rigid_body_gain, slip_loop_poles, torsional_decay
from loco_slip_control.reference import static_wheel_load

DT = 1e-3


@pytest.fixture(scope="module")
def model(params):
    return mpc.mpc_model(params, DT, 20)


def _parameters(params, model, rate=None, iterations=200, tolerance=1e-12):
    return mpc.mpc_parameters(params, model, rate_limit=rate, iterations=iterations, tolerance=tolerance)


def test_reduced_model_is_the_rigid_wheelset_with_the_motor_lag(params, model):
    """Continuous model of the docstring, scaled by v_smax and T_Mmax, discretised by ZOH."""
    k, tau = rigid_body_gain(params), params.traction.tau_M
    t_max = max_motor_torque(params.traction, params.geometry)
    sys = control.c2d(
        control.ss([[0.0, k * t_max / V_SMAX], [0.0, -1.0 / tau]], [[0.0], [1.0 / tau]], np.eye(2), 0.0), DT, "zoh"
    )
    np.testing.assert_allclose(model.A, sys.A, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(model.B, sys.B, rtol=1e-12, atol=1e-15)


def test_lq_gain_agrees_with_python_control_dlqr(model):
    K, P, _ = control.dlqr(model.A, model.B, model.Q, model.R)
    np.testing.assert_allclose(model.K_lq, np.asarray(K)[0], rtol=1e-8)
    np.testing.assert_allclose(model.P, P, rtol=1e-8)


@pytest.mark.parametrize("horizon", [1, 5, 20, 40])
def test_unconstrained_first_move_is_the_lq_feedback(params, horizon):
    """With the Riccati terminal weight the condensed QP's unconstrained first move is -K_lq x0 for any horizon."""
    model = mpc.mpc_model(params, DT, horizon)
    first = np.linalg.solve(model.H, model.F)[0]
    np.testing.assert_allclose(first, model.K_lq, rtol=1e-9)
    assert np.linalg.cond(model.H) < 2.0  # the docstring's conditioning claim


@pytest.mark.parametrize("sigma, torque_offset", [(0.02, 0.0), (-0.01, 30.0), (0.005, -50.0), (0.0, 80.0)])
def test_mpc_step_without_active_bounds_commands_the_lq_feedback(params, model, sigma, torque_offset):
    p = _parameters(params, model, rate=1e9)
    state = mpc.mpc_state(model.horizon)
    work = np.zeros(5 * model.horizon)
    force, accel, v, ref, upper = 30e3, 0.1, 10.0, 0.02, 1e6
    load = smc.load_torque(params.geometry.r / params.traction.R, 1.0 / model.k, force, accel)
    applied = load + torque_offset
    t_react = mpc.mpc_step(state, p, DT, ref + sigma / v, ref, v, upper, force, accel, applied, work)
    x0 = np.array([sigma / V_SMAX, torque_offset / model.torque_scale])
    expected = load - model.torque_scale * model.K_lq @ x0
    assert upper - t_react == pytest.approx(expected, abs=1e-6 * model.torque_scale)


def _box_qp_reference(model, x0, lower, upper):
    c = model.F @ x0
    result = scipy.optimize.minimize(
        lambda z: 0.5 * z @ model.H @ z + z @ c,
        np.clip(np.zeros(model.horizon), lower, upper),
        jac=lambda z: model.H @ z + c,
        bounds=list(zip(lower, upper)),
        method="L-BFGS-B",
        options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 1000},
    )
    return result.x


def test_box_qp_solver_agrees_with_scipy_where_bounds_are_active(params, model):
    rng = np.random.default_rng(3)
    p = _parameters(params, model)
    n = model.horizon
    active = 0
    for _ in range(40):
        x0 = rng.normal(0.0, [0.3, 0.2])
        lower = np.sort(rng.uniform(-0.3, 0.0, n))[::-1]
        upper = np.sort(rng.uniform(0.0, 0.3, n))
        z = np.zeros(n)
        mpc.solve_box_qp(p, x0[0], x0[1], lower, upper, z, np.zeros(3 * n))
        reference = _box_qp_reference(model, x0, lower, upper)
        linear = model.F @ x0

        def cost(u):
            return 0.5 * u @ model.H @ u + u @ linear

        assert cost(z) <= cost(reference) + 1e-10
        np.testing.assert_allclose(z, reference, atol=1e-6)
        assert np.all(z >= lower) and np.all(z <= upper)
        active += np.any(np.isclose(z, lower) | np.isclose(z, upper))
    assert active > 10  # the cases do exercise the bounds


def test_bounds_and_rate_limits_hold_in_a_random_run(params, model):
    rate = max_motor_torque(params.traction, params.geometry) / params.traction.tau_M
    p = _parameters(params, model, iterations=30, tolerance=1e-6)
    state = mpc.mpc_state(model.horizon)
    work = np.zeros(5 * model.horizon)
    rng = np.random.default_rng(5)
    upper = 4000.0
    last = None
    for k in range(5000):
        if k % 700 == 0:
            upper = rng.uniform(0.0, 6400.0)  # the ceiling moves (the notch), down at once
        fell = last is not None and last > upper
        t_react = mpc.mpc_step(
            state,
            p,
            DT,
            rng.uniform(0.0, 0.1),
            0.02,
            rng.uniform(2.0, 30.0),
            upper,
            rng.uniform(0.0, 80e3),
            rng.uniform(-0.5, 0.5),
            rng.uniform(0.0, 6400.0),
            work,
        )
        command = upper - t_react
        assert 0.0 <= t_react <= upper and 0.0 <= command <= upper
        if last is not None and not fell:
            assert abs(command - last) <= rate * DT * (1.0 + 1e-9)
        if fell:
            assert command <= upper
        last = command


def test_falling_ceiling_passes_at_once(params, model):
    p = _parameters(params, model)
    state = mpc.mpc_state(model.horizon)
    work = np.zeros(5 * model.horizon)
    load = params.geometry.r / params.traction.R * 30e3
    for _ in range(200):  # far below the reference (sigma = -0.5 m/s): the command rises to the ceiling
        t = mpc.mpc_step(state, p, DT, 0.0, 0.05, 10.0, 5000.0, 30e3, 0.0, load, work)
    assert t == pytest.approx(0.0, abs=1e-6)
    t = mpc.mpc_step(state, p, DT, 0.0, 0.05, 10.0, 1000.0, 30e3, 0.0, load, work)
    assert t == pytest.approx(0.0, abs=1e-9)  # the command is the new ceiling at once


def test_lq_feedback_on_the_full_wheelset_keeps_the_torsional_modes_stable(params, model):
    """The unconstrained law (N m per m/s on the slip velocity, per N m on T_M) on G_M G_new with its 61/75 Hz
    modes, computed one period late: stable, the modes keep >= 60 % of their open-loop decay."""
    gain_slip = model.K_lq[0] * model.torque_scale / model.slip_scale
    gain_torque = model.K_lq[1]
    poles = slip_loop_poles(params, DT, gain_slip, gain_torque)
    assert np.max(np.abs(poles)) < 1.0
    assert torsional_decay(poles, DT) >= 0.6 * torsional_decay(slip_loop_poles(params, DT, 0.0), DT)


def _estimate(params, lam22, v=10.0):
    q0 = static_wheel_load(params)
    return Estimate(
        stamp_ns=1,
        velocity=v,
        acceleration=0.2,
        normal_force=np.full(4, 2 * q0),
        adhesion_coefficient=np.full(4, 0.03),
        slip_ratio=np.array([0.005, 0.005, 0.005, lam22]),
        adhesion_force=np.full(4, 0.03 * 2 * q0),
        wheel_surface_velocity=np.full(4, v),
    )


def _omega(params, v, lam):
    return v * (1.0 + np.asarray(lam)) * params.traction.R / params.geometry.r


@pytest.mark.parametrize("field", ["adhesion_force", "acceleration", "slip_ratio", "velocity"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_input_falls_back_and_holds(params, tables, field, bad):
    ctrl = make_controller(params, DT, ControllerConfig(kind="mpc"), tables=tables)
    omega = _omega(params, 10.0, [0.005, 0.005, 0.005, 0.2])
    applied = np.full(4, 3000.0)
    for _ in range(300):
        cmd = ctrl.step(_estimate(params, 0.2), omega, applied, 8)
    held = cmd.reaction_torque
    assert held > 0.0
    est = _estimate(params, 0.2)
    if field in ("adhesion_force", "slip_ratio"):
        getattr(est, field)[3] = bad
    else:
        setattr(est, field, bad)
    for _ in range(20):
        cmd = ctrl.step(est, omega, np.full(4, bad), 8)
        assert cmd.mode == MODE_FALLBACK and cmd.fault_flags & FAULT_INPUT_NAN
        assert cmd.reaction_torque == pytest.approx(held)
        assert np.isfinite(cmd.torque_setpoint).all() and (cmd.torque_setpoint >= 0.0).all()
        assert (cmd.torque_setpoint <= torque_setpoint(8, omega, params.traction, params.geometry) + 1e-9).all()


def test_without_torque_feedback_the_model_predicts_the_applied_torque(params, tables):
    """A NaN torque feedback is not a fault for the MPC: its lag model stands in; the command stays bounded."""
    ctrl = make_controller(params, DT, ControllerConfig(kind="mpc"), tables=tables)
    omega = _omega(params, 10.0, [0.005, 0.005, 0.005, 0.2])
    for _ in range(500):
        cmd = ctrl.step(_estimate(params, 0.2), omega, np.full(4, math.nan), 8)
        assert np.isfinite(cmd.torque_setpoint).all() and cmd.mode != MODE_FALLBACK
    assert cmd.reaction_torque > 0.0


def test_scenario_section_and_bad_keys():
    config = controller_config({"kind": "mpc", "mpc": {"horizon": 10, "rate_limit_Nm_per_s": 5e4}}, "s.yaml")
    assert config.mpc == MPCSettings(horizon=10, rate_limit_Nm_per_s=5e4)
    with pytest.raises(ConfigError, match="controller.mpc.weights: unknown key"):
        controller_config({"kind": "mpc", "mpc": {"weights": 1}}, "s.yaml")
    for bad in ({"horizon": 0}, {"horizon": 2.5}, {"rate_limit_Nm_per_s": -1.0}, {"iterations": 0}):
        with pytest.raises(ConfigError, match="controller.mpc."):
            controller_config({"kind": "mpc", "mpc": bad}, "s.yaml")
