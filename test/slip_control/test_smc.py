"""Kind 'smc' (smc.py): the sliding surface (2.16), its boundary layer (2.17), the derivation of K and delta,
the integral variant, and the controller-level fallback."""

import dataclasses
import math

import numpy as np
import pytest

from loco_core.signals import FAULT_INPUT_NAN, MODE_FALLBACK, MODE_SLIP_CONTROL, Estimate
from loco_core.traction import max_motor_torque, torque_setpoint
from loco_slip_control import smc
from loco_slip_control.controller import ControllerConfig, SMCSettings, controller_config, make_controller
from loco_slip_control.plant import V_SMAX, rigid_body_gain, slip_loop_poles, torsional_decay
from loco_slip_control.reference import static_wheel_load

DT = 1e-3


@pytest.fixture(scope="module")
def design(params):
    return smc.smc_design(params)


def _law(params, design):
    return smc.smc_parameters(params, design), np.zeros(smc.STATE_SIZE)


# --- (2.16), (2.17) ------------------------------------------------------------------------------


def test_sliding_variable_is_2_16_in_slip_velocity():
    assert smc.sliding_variable(0.03, 0.02, 10.0) == pytest.approx(0.1)  # v (lambda - lambda_R)
    assert smc.sliding_variable(0.02, 0.02, 10.0) == 0.0
    assert smc.sliding_variable(0.01, 0.02, 5.0) == pytest.approx(-0.05)


@pytest.mark.parametrize("delta", [0.01, 0.28, 1.0])
def test_switching_is_2_17_inside_and_outside_the_boundary_layer(delta):
    f = smc.switching
    assert f(0.0, delta) == 0.0
    assert f(delta, delta) == pytest.approx(0.5) and f(-delta, delta) == pytest.approx(-0.5)
    small = 1e-3 * delta  # inside: linear, slope 1/delta
    assert f(small, delta) == pytest.approx(small / delta, rel=2e-3)
    assert f(100 * delta, delta) == pytest.approx(100 / 101)  # outside: the sign, to 1 %
    s = np.linspace(-20 * delta, 20 * delta, 4001)
    values = np.array([f(x, delta) for x in s])
    assert np.all(np.abs(values) < 1.0) and np.all(np.diff(values) > 0.0)  # bounded, increasing
    np.testing.assert_allclose(values, -values[::-1], atol=1e-15)  # odd


# --- the derivation (smc_design) -------------------------------------------------------------------


def test_boundary_layer_gives_the_layer_loop_its_damping_ratio(params, design):
    """Inside the layer tau_M sigma'' + sigma' + k (K/delta) sigma = 0: its roots have damping ratio zeta."""
    tau = params.traction.tau_M
    roots = np.roots([tau, 1.0, design.k * design.K / design.delta])
    zeta = -roots[0].real / abs(roots[0])
    assert zeta == pytest.approx(1.0 / math.sqrt(2.0), rel=1e-9)
    assert design.k == pytest.approx(rigid_body_gain(params))
    assert design.natural_frequency == pytest.approx(abs(roots[0]))


def test_switching_gain_reaches_the_layer_from_v_smax_in_the_reaching_time(params, design):
    """k (K f(v_smax) - dT) = v_smax / t_r: the reaching rate at 1 m/s (5.10a) with the adhesion torque error."""
    rate = design.k * (design.K * smc.switching(V_SMAX, design.delta) - design.adhesion_torque_error)
    assert rate == pytest.approx(V_SMAX / 0.5, rel=1e-9)
    assert design.adhesion_torque_error == pytest.approx(params.geometry.r / params.traction.R * 500.0)
    assert design.K < max_motor_torque(params.traction, params.geometry)
    slower = smc.smc_design(params, reaching_time_s=1.0)
    assert slower.K < design.K and slower.delta < design.delta  # a slower reaching needs less gain


def test_noise_bound_on_delta_is_inactive_with_the_projects_sensors(params, design):
    assert design.delta > 3 * SMCSettings().slip_resolution_mps * 10
    wide = smc.smc_design(params, slip_resolution_mps=0.2)
    assert wide.delta == pytest.approx(0.6) and wide.K == pytest.approx(design.K)


def test_infeasible_reaching_time_is_refused(params):
    with pytest.raises(ValueError, match="reaching_time_s"):
        smc.smc_design(params, reaching_time_s=0.05)


def test_boundary_layer_keeps_the_torsional_modes_damped_and_a_narrower_one_would_not(params, design):
    """The delayed discrete loop on the full wheelset (G_M, G_new with its 61/75 Hz modes): at K/delta the
    torsional decay keeps >= 80 % of the open loop's; a layer 8x narrower makes the modes grow (chattering)."""
    open_loop = torsional_decay(slip_loop_poles(params, DT, 0.0), DT)
    layer = torsional_decay(slip_loop_poles(params, DT, design.boundary_gain), DT)
    assert layer >= 0.8 * open_loop
    narrow = torsional_decay(slip_loop_poles(params, DT, 8.0 * design.boundary_gain), DT)
    assert narrow < 0.0


# --- the law (smc_step) ----------------------------------------------------------------------------


@pytest.mark.parametrize("sigma_over_delta", [-30.0, -1.0, -0.1, 0.0, 0.1, 1.0, 30.0])
def test_reaction_is_the_equivalent_control_plus_the_switching_term(params, design, sigma_over_delta):
    p, state = _law(params, design)
    upper, force, accel, v, ref = 6000.0, 40e3, 0.2, 10.0, 0.02
    sigma = sigma_over_delta * design.delta
    load = params.geometry.r / params.traction.R * force + accel / design.k
    t = smc.smc_step(state, p, DT, ref + sigma / v, ref, v, upper, force, accel)
    expected = upper - load + design.K * sigma / (abs(sigma) + design.delta)
    assert t == pytest.approx(min(max(expected, 0.0), upper), abs=1e-9)
    assert state[smc.REACTION] == t and state[smc.INTEGRAL] == 0.0  # no integral in the plain law


def test_reaction_increases_with_s_and_stays_within_its_bounds(params, design):
    p, state = _law(params, design)
    upper = 3000.0
    s = np.linspace(-0.05, 0.2, 501)
    t = np.array([smc.smc_step(state, p, DT, 0.02 + x, 0.02, 10.0, upper, 30e3, 0.0) for x in s])
    assert np.all(np.diff(t) >= 0.0) and t.min() == 0.0 and t.max() <= upper
    assert t[-1] > t[0]


def test_integral_variant_integrates_the_switching_function_and_is_clamped(params):
    design = smc.smc_design(params, integral=True)
    p, state = _law(params, design)
    sigma = 0.5 * design.delta  # f = 1/3
    load_force = 30e3
    lam = 0.02 + sigma / 10.0
    for k in range(1, 101):
        smc.smc_step(state, p, DT, lam, 0.02, 10.0, 6000.0, load_force, 0.0)
        assert state[smc.INTEGRAL] == pytest.approx(k * DT * design.K / design.tau_I / 3.0, rel=1e-9)
    for _ in range(20000):  # winds up to its limit, no further
        smc.smc_step(state, p, DT, lam, 0.02, 10.0, 6000.0, load_force, 0.0)
    assert state[smc.INTEGRAL] == pytest.approx(design.K)
    before = state[smc.INTEGRAL]  # saturated at the ceiling: no further winding
    t = smc.smc_step(state, p, DT, 0.5, 0.02, 10.0, 100.0, 0.0, 0.0)
    assert t == 100.0 and state[smc.INTEGRAL] == before
    hold = smc.smc_hold(state, 50.0)  # fallback: held, clipped, integral frozen
    assert hold == 50.0 and state[smc.INTEGRAL] == before


def test_integral_variant_removes_the_offset_a_biased_load_estimate_leaves(params):
    """Rigid wheelset with the motor lag, the load estimate b = 300 N m high: the plain law settles where
    K f(sigma) = b, sigma = delta b / (K - b) (above the reference, within the layer), the integral one on
    the surface."""
    settled = {}
    for integral in (False, True):
        design = smc.smc_design(params, integral=integral)
        p, state = _law(params, design)
        k, tau, v = design.k, params.traction.tau_M, 10.0
        t_l, bias, upper, lam_r = 2000.0, -300.0, 6000.0, 0.02
        sigma, t_m = 0.0, upper
        for _ in range(20000):
            t_react = smc.smc_step(
                state,
                p,
                DT,
                lam_r + sigma / v,
                lam_r,
                v,
                upper,
                (t_l - bias) * params.traction.R / params.geometry.r,
                0.0,
            )
            t_m += DT / tau * ((upper - t_react) - t_m)
            sigma += DT * k * (t_m - t_l)
        settled[integral] = sigma
    design = smc.smc_design(params)
    assert settled[False] == pytest.approx(design.delta * 300.0 / (design.K - 300.0), rel=1e-3)
    assert abs(settled[True]) < 1e-4 * design.delta


# --- the controller (kind smc) ---------------------------------------------------------------------


def _estimate(params, lam22, force=None, acceleration=0.2, v=10.0):
    q0 = static_wheel_load(params)
    return Estimate(
        stamp_ns=1,
        velocity=v,
        acceleration=acceleration,
        normal_force=np.full(4, 2 * q0),
        adhesion_coefficient=np.full(4, 0.03),
        slip_ratio=np.array([0.005, 0.005, 0.005, lam22]),
        adhesion_force=np.full(4, 0.03 * 2 * q0) if force is None else force,
        wheel_surface_velocity=np.full(4, v),
    )


def _omega(params, v, lam):
    return v * (1.0 + np.asarray(lam)) * params.traction.R / params.geometry.r


@pytest.mark.parametrize("integral", [False, True])
def test_a_slipping_rear_axle_is_cut_towards_its_load_torque(params, tables, integral):
    ctrl = make_controller(params, DT, ControllerConfig(kind="smc", smc=SMCSettings(integral=integral)), tables=tables)
    omega = _omega(params, 10.0, [0.005, 0.005, 0.005, 0.2])
    for _ in range(600):
        cmd = ctrl.step(_estimate(params, 0.2), omega, np.zeros(4), 8)
    q0 = static_wheel_load(params)
    load = params.geometry.r / params.traction.R * 0.03 * 2 * q0 + 0.2 / rigid_body_gain(params)
    design = smc.smc_design(params)
    assert cmd.mode == MODE_SLIP_CONTROL
    assert cmd.reaction_torque > 0.0
    # far outside the layer: T_22 about the load torque less the switching gain (less the damping term)
    assert cmd.torque_setpoint[3] <= load - 0.5 * design.K


@pytest.mark.parametrize("field", ["adhesion_force", "acceleration"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_equivalent_control_input_falls_back_and_holds(params, tables, field, bad):
    ctrl = make_controller(params, DT, ControllerConfig(kind="smc"), tables=tables)
    omega = _omega(params, 10.0, [0.005, 0.005, 0.005, 0.2])
    for _ in range(300):
        cmd = ctrl.step(_estimate(params, 0.2), omega, np.zeros(4), 8)
    held = cmd.reaction_torque
    est = _estimate(params, 0.2)
    if field == "adhesion_force":
        est.adhesion_force[3] = bad
    else:
        est.acceleration = bad
    for _ in range(20):
        cmd = ctrl.step(est, omega, np.zeros(4), 8)
        assert cmd.mode == MODE_FALLBACK and cmd.fault_flags & FAULT_INPUT_NAN
        assert cmd.reaction_torque == pytest.approx(held)
        assert np.isfinite(cmd.torque_setpoint).all() and (cmd.torque_setpoint >= 0.0).all()
        assert (cmd.torque_setpoint <= torque_setpoint(8, omega, params.traction, params.geometry) + 1e-9).all()


def test_scenario_section_and_bad_keys(params):
    config = controller_config({"kind": "smc", "smc": {"integral": True}}, "s.yaml")
    assert config.smc.integral is True and config.kind == "smc"
    from loco_core.errors import ConfigError

    with pytest.raises(ConfigError, match="controller.smc.gain: unknown key"):
        controller_config({"kind": "smc", "smc": {"gain": 1.0}}, "s.yaml")
    with pytest.raises(ConfigError, match="smc.integral"):
        controller_config({"kind": "smc", "smc": {"integral": "yes"}}, "s.yaml")
    with pytest.raises(ConfigError, match="smc.reaching_time_s"):
        controller_config({"kind": "smc", "smc": {"reaching_time_s": 0.0}}, "s.yaml")


@pytest.mark.slow
def test_integral_variant_on_sec5_6_suppresses_the_drop_to_low(params):
    """sec5_6 to 9 s (wet, dry, the drop to low at 6 s), kind smc with integral: the seed's 1.4 s."""
    from loco_offline.closed_loop import OfflineLoop
    from loco_analysis.robustness import EXCURSION_FACTOR, excursion_times
    from loco_core.params import CONFIG_DIR
    from loco_core.scenario import load_scenario
    from loco_slip_control.reference import cached_reference_tables

    scenario = dataclasses.replace(
        load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml"),
        duration_s=9.0,
        controller={"kind": "smc", "smc": {"integral": True}},
    )
    recording = OfflineLoop(scenario).run()
    truths = recording.truths
    t = np.array([x.stamp_ns for x in truths]) * 1e-9
    lam = np.array([x.slip_ratio for x in truths])
    load = np.array([x.normal_force for x in truths]) / 2.0
    v = np.array([x.velocity for x in truths])
    tables = cached_reference_tables(recording.params)
    index = np.full(t.size, tables.level_index("low"))
    peak = np.column_stack([tables.peak_arrays(index, load[:, j], v)[0] for j in range(4)])
    (window,) = excursion_times(t, lam, EXCURSION_FACTOR * peak, [6.0])
    assert max(window["suppression_s"].values()) <= 1.4
    reference = np.array([c.slip_ratio_reference for c in recording.commands])
    late = t > 8.0
    assert np.all(lam[late, 3] <= 1.1 * reference[late])
