"""Kind 'robust': reference margin, anti-windup against the notch ceiling, the ceiling's rate limit."""

import dataclasses
import math

import numpy as np
import pytest

from loco_core.errors import ConfigError
from loco_core.signals import Estimate
from loco_core.traction import max_motor_torque, torque_setpoint
from loco_slip_control.controller import (
    ControllerConfig,
    RobustSettings,
    SlipController,
    controller_config,
    make_controller,
)
from loco_slip_control.pi_slip import PIGains, PISlipController
from loco_slip_control.reference import static_wheel_load

DT = 1e-3


def _estimate(params, v=10.0, lam22=0.01, mu=0.05):
    q0 = static_wheel_load(params)
    return Estimate(
        stamp_ns=1,
        velocity=v,
        acceleration=0.2,
        normal_force=np.full(4, 2 * q0),
        adhesion_coefficient=np.full(4, mu),
        slip_ratio=np.array([0.01, 0.01, 0.01, lam22]),
        adhesion_force=np.full(4, mu * 2 * q0),
        wheel_surface_velocity=np.full(4, v),
    )


def _omega(params, v=10.0, lam=0.01):
    return np.full(4, v * (1.0 + lam) * params.traction.R / params.geometry.r)


def test_robust_reference_is_the_margin_times_the_seeds(params, tables):
    seed = SlipController(params, DT, ControllerConfig(kind="seed"), tables=tables)
    robust = SlipController(
        params,
        DT,
        ControllerConfig(kind="robust", robust=RobustSettings(reference_margin=0.7, reference="levels")),
        tables=tables,
    )
    for lam, mu in ((0.01, 0.05), (0.06, 0.028), (0.004, 0.3)):
        a = seed.step(_estimate(params, lam22=lam, mu=mu), _omega(params, lam=lam), np.zeros(4), 8)
        b = robust.step(_estimate(params, lam22=lam, mu=mu), _omega(params, lam=lam), np.zeros(4), 8)
        assert b.detected_level == a.detected_level  # Algorithm 1 as the seed's
        assert b.slip_ratio_reference == pytest.approx(0.7 * a.slip_ratio_reference, rel=1e-12)


def test_ceiling_rises_at_the_set_rate_and_falls_at_once(params, tables):
    settings = RobustSettings(ceiling_rise_time_s=0.5, hold_on_ceiling_rise=True, reference="levels")
    ctrl = SlipController(params, DT, ControllerConfig(kind="robust", robust=settings), tables=tables)
    omega = _omega(params)
    t_star = torque_setpoint(8, omega, params.traction, params.geometry)
    rate = max_motor_torque(params.traction, params.geometry) / 0.5
    rear = [ctrl.step(_estimate(params), omega, np.zeros(4), 8).torque_setpoint[3] for _ in range(1000)]
    rear = np.array(rear)
    # no slip (lambda_hat far below lambda_R): no reaction, so T_22 is the ceiling, rising by rate*dt a period
    np.testing.assert_allclose(np.diff(rear[: int(t_star[3] / (rate * DT)) - 1]), rate * DT, rtol=1e-9)
    assert rear[-1] == pytest.approx(t_star[3], rel=1e-12)
    low = torque_setpoint(4, omega, params.traction, params.geometry)
    cmd = ctrl.step(_estimate(params), omega, np.zeros(4), 4)
    assert cmd.torque_setpoint[3] == pytest.approx(low[3], rel=1e-12)  # down with T* in one period


def test_notch_increase_while_slip_limited_holds_the_torque(params, tables):
    """Anti-windup against the notch ceiling: the seed's T = T* - T_react jumps by the notch's step;
    robust holds T_22 and lets the PI give torque back as the slip allows."""
    results = {}
    for kind, settings in (
        ("seed", RobustSettings()),
        ("robust", RobustSettings(ceiling_rise_time_s=None, reference="levels")),
    ):
        ctrl = SlipController(params, DT, ControllerConfig(kind=kind, robust=settings), tables=tables)
        lam = 0.05
        for _ in range(5):  # Algorithm 1's level and lambda_R at the slip ratio just beyond lambda_R
            reference = ctrl.step(
                _estimate(params, v=4.0, lam22=lam, mu=0.055), _omega(params, 4.0, lam), np.zeros(4), 5
            ).slip_ratio_reference
            lam = 1.3 * reference  # a moderate reaction
        ctrl.reset()
        slipping, omega = _estimate(params, v=4.0, lam22=lam, mu=0.055), _omega(params, 4.0, lam)
        for _ in range(1000):
            before = ctrl.step(slipping, omega, np.zeros(4), 5)
        t_star_5 = torque_setpoint(5, omega, params.traction, params.geometry)[3]
        assert 100.0 < before.reaction_torque < t_star_5 - 100.0  # slip-limited at notch 5, not saturated
        after = ctrl.step(slipping, omega, np.zeros(4), 8)
        results[kind] = after.torque_setpoint[3] - before.torque_setpoint[3]
    step = (
        torque_setpoint(8, omega, params.traction, params.geometry)
        - torque_setpoint(5, omega, params.traction, params.geometry)
    )[3]
    assert results["seed"] > 0.9 * step  # the seed passes the step on
    assert abs(results["robust"]) < 0.02 * step  # robust: only the PI's own one-period change


def test_pi_shift_moves_output_and_integrator_together():
    pi = PISlipController(PIGains(2000.0, 5000.0, 1 / 2000.0), PIGains(4000.0, 3e4, 1 / 4000.0), DT)
    for _ in range(50):
        pi.step(0.05, 0.03, 10.0, 5000.0)
    twin = PISlipController(pi.slow, pi.fast, DT)
    twin.integrator, twin.reaction = pi.integrator, pi.reaction
    pi.shift(300.0)
    assert pi.integrator == pytest.approx(twin.integrator + 300.0) and pi.reaction == pytest.approx(
        twin.reaction + 300.0
    )
    # the next output is the unshifted one plus the shift (same error, no clipping in between)
    assert pi.step(0.05, 0.03, 10.0, 1e5) == pytest.approx(twin.step(0.05, 0.03, 10.0, 1e5) + 300.0, rel=1e-12)


def test_robust_settings_are_validated_and_read_from_a_scenario_mapping():
    config = controller_config(
        {"kind": "robust", "robust": {"reference_margin": 0.8, "ceiling_rise_time_s": None}}, "x.yaml"
    )
    assert config.robust == RobustSettings(reference_margin=0.8, ceiling_rise_time_s=None)
    with pytest.raises(ConfigError, match=r"x.yaml: controller.robust.margin: unknown key"):
        controller_config({"kind": "robust", "robust": {"margin": 0.8}}, "x.yaml")
    with pytest.raises(ConfigError, match=r"controller.robust.reference_margin: must be in"):
        controller_config({"kind": "robust", "robust": {"reference_margin": math.nan}}, "x.yaml")
    with pytest.raises(ConfigError, match=r"controller.robust.ceiling_rise_time_s"):
        controller_config({"kind": "robust", "robust": {"ceiling_rise_time_s": 0.0}}, "x.yaml")


def test_seed_kind_ignores_the_robust_settings(params, tables):
    """kind 'seed' stays the seed's method whatever the robust section says."""
    plain = make_controller(params, DT, ControllerConfig(kind="seed"), tables=tables)
    other = make_controller(
        params,
        DT,
        ControllerConfig(
            kind="seed",
            robust=RobustSettings(reference_margin=0.5, ceiling_rise_time_s=0.1, hold_on_ceiling_rise=False),
        ),
        tables=tables,
    )
    rng = np.random.default_rng(3)
    for k in range(500):
        lam = float(rng.uniform(0.0, 0.1))
        notch = 8 if k < 250 else 4 + k % 5
        a = plain.step(_estimate(params, lam22=lam, mu=0.03), _omega(params, lam=lam), np.zeros(4), notch)
        b = other.step(_estimate(params, lam22=lam, mu=0.03), _omega(params, lam=lam), np.zeros(4), notch)
        np.testing.assert_array_equal(a.torque_setpoint, b.torque_setpoint)
        assert a.slip_ratio_reference == b.slip_ratio_reference


def test_reset_restarts_the_ceiling(params, tables):
    ctrl = make_controller(params, DT, ControllerConfig(kind="robust"), tables=tables)
    first = [ctrl.step(_estimate(params), _omega(params), np.zeros(4), 8).torque_setpoint[3] for _ in range(20)]
    ctrl.reset()
    again = [ctrl.step(_estimate(params), _omega(params), np.zeros(4), 8).torque_setpoint[3] for _ in range(20)]
    np.testing.assert_array_equal(first, again)
    assert dataclasses.is_dataclass(ctrl.robust)


def _front_slipping(params, lam11, lam22=0.005, mu=0.05, v=10.0):
    """Every motor at the same speed, but axle 11's wheel larger (worn the other way): it runs lam11, the
    others lam22. The speed-differential PD sees nothing; only axle 11's own slip tells."""
    est = _estimate(params, v=v, lam22=lam22, mu=mu)
    est.slip_ratio[:] = (lam11, lam22, lam22, lam22)
    return est, np.full(4, v * (1.0 + lam22) * params.traction.R / params.geometry.r)


def test_axle_guard_holds_a_slipping_front_axle_with_the_rear_pi_on_its_own_slip(params, tables):
    """A front axle above lambda_R while the rear is fine: without the guard nothing acts on its own slip
    (the PD only equalises speeds); with it, T_11 <= T_c - T_guard, T_guard the seed's PI on lambda_11."""
    guarded = SlipController(params, DT, ControllerConfig(kind="robust"), tables=tables)
    unguarded = SlipController(
        params, DT, ControllerConfig(kind="robust", robust=RobustSettings(axle_guard=False)), tables=tables
    )
    reference_pi = PISlipController(PIGains.slow(params.controller), PIGains.fast(params.controller), DT)
    est, omega = _front_slipping(params, lam11=0.08)
    ceiling = 0.0
    for _ in range(600):  # the ceiling reaches T* (0.5 s) and the guard builds up
        a = guarded.step(est, omega, np.zeros(4), 8)
        b = unguarded.step(est, omega, np.zeros(4), 8)
        ceiling, rise = guarded._ceiling[0], guarded._ceiling[0] - ceiling
        if rise > 0.0 and reference_pi.reaction > 0.0:
            reference_pi.shift(rise)  # the anti-windup against the ceiling's rise, as the rear's
        t_guard = reference_pi.step(0.08, a.slip_ratio_reference, 10.0, ceiling)
        assert a.torque_setpoint[0] == pytest.approx(min(b.torque_setpoint[0], ceiling - t_guard), rel=1e-9, abs=1e-9)
    assert t_guard > 0.2 * ceiling and a.torque_setpoint[0] < 0.8 * b.torque_setpoint[0]
    np.testing.assert_array_equal(a.torque_setpoint[1:], b.torque_setpoint[1:])  # the others untouched


def test_axle_guard_gives_the_torque_back_below_the_reference(params, tables):
    guarded = SlipController(params, DT, ControllerConfig(kind="robust"), tables=tables)
    unguarded = SlipController(
        params, DT, ControllerConfig(kind="robust", robust=RobustSettings(axle_guard=False)), tables=tables
    )
    slipping, omega_slip = _front_slipping(params, lam11=0.08)
    calm, omega = _front_slipping(params, lam11=0.005)
    for _ in range(600):
        guarded.step(slipping, omega_slip, np.zeros(4), 8)
        unguarded.step(slipping, omega_slip, np.zeros(4), 8)
    for _ in range(2000):  # the fast set unwinds the guard to zero within ~0.5 s
        a = guarded.step(calm, omega, np.zeros(4), 8)
        b = unguarded.step(calm, omega, np.zeros(4), 8)
    np.testing.assert_array_equal(a.torque_setpoint, b.torque_setpoint)


def test_axle_guard_holds_on_an_unusable_estimate(params, tables):
    from loco_core.signals import STATUS_NOT_CONVERGED

    ctrl = SlipController(params, DT, ControllerConfig(kind="robust"), tables=tables)
    est, omega = _front_slipping(params, lam11=0.08)
    for _ in range(600):
        ctrl.step(est, omega, np.zeros(4), 8)
    held = ctrl._guard[0, 1]
    bad = dataclasses.replace(est, status=STATUS_NOT_CONVERGED)
    bad.slip_ratio[0] = math.nan
    for _ in range(50):
        cmd = ctrl.step(bad, omega, np.zeros(4), 8)
    assert ctrl._guard[0, 1] == pytest.approx(held) and cmd.torque_setpoint[0] <= ctrl._ceiling[0] - held + 1e-9


def test_the_reference_margin_is_what_keeps_worn_wheels_within_the_seeds_suppression_time():
    """A hard case: a light train at 8 m/s, wheels worn +-0.7 %, a notch increase 4 -> 8 in very low
    adhesion. With the default margin every axle is back under 1.25 x its true peak within the seed's 1.4 s
    (Section 5.6); at the seed's margin 1.0 one is not, however the rest of robust's PI structure acts (the
    re-adhesion cut and the guard's own-load reference off: with them this case is within 1.4 s at either
    margin; test_readhesion.py pins the margin with them on)."""
    from loco_analysis.damping_study import suppression_s
    from loco_core.params import CONFIG_DIR
    from loco_core.scenario import load_scenario
    from loco_offline.closed_loop import OfflineLoop
    from loco_slip_control.reference import cached_reference_tables

    base = load_scenario(CONFIG_DIR / "scenarios" / "sec5_6.yaml")

    def worst_suppression(robust: dict) -> float:
        scenario = dataclasses.replace(
            base,
            duration_s=4.0,
            initial_velocity_mps=8.0,
            rail_angle_rad=0.0,
            controller={"kind": "robust", "robust": robust},
            adhesion_schedule=((0.0, "very_low"),),
            notch_schedule=((0.0, 4), (1.0, 8)),
            wheel_radius_error=(0.007, -0.007, 0.007, -0.007),
        )
        recording = OfflineLoop(scenario).run()
        return suppression_s(recording, "very_low", cached_reference_tables(recording.params), event_s=1.0)

    assert RobustSettings().reference_margin < 1.0
    alone = {"readhesion_cut": None, "guard_own_load": False}  # the PI structure before the cut and own-load
    assert worst_suppression(alone) <= 1.4
    assert worst_suppression({**alone, "reference_margin": 1.0}) > 1.4
