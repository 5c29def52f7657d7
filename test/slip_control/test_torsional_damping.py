"""Kind robust's active damping of the drive's torsional modes (RobustSettings.torsional_damping)."""

import math

import numpy as np
import pytest

from loco_slip_control.controller import (
    BP_SCALE,
    TORSIONAL_BAND_HZ,
    TORSIONAL_Q,
    RobustSettings,
    _damp_torsion,
    torsional_damping_state,
)

DT = 1e-3
TAU_M = 0.05


def test_the_term_is_c_tau_m_times_the_rate_of_the_band_passed_motor_speed():
    """Against scipy's own filter of the same band-pass: T_ij -= c tau_M d/dt BP(omega_Mij)."""
    from scipy import signal

    c = 250.0
    state = torsional_damping_state(c, TAU_M, DT)
    f0 = math.sqrt(TORSIONAL_BAND_HZ[0] * TORSIONAL_BAND_HZ[1])
    t = np.arange(400) * DT
    omega = 300.0 + 0.2 * np.sin(2 * np.pi * f0 * t)[:, None] * np.array([1.0, 0.5, -1.0, 2.0])  # within the room
    ceiling = np.full(4, 6000.0)
    terms = []
    for row in omega:
        out = np.full(4, 3000.0)
        _damp_torsion(state, c, row, ceiling, out)
        terms.append(3000.0 - out)
    b, a = signal.iirpeak(f0, TORSIONAL_Q, fs=1 / DT)
    bp, _ = signal.lfilter(b, a, omega, axis=0, zi=signal.lfilter_zi(b, a)[:, None] * omega[0])  # from steady state
    expected = c * TAU_M * np.diff(bp, axis=0) / DT
    np.testing.assert_allclose(np.array(terms)[1:], expected, rtol=1e-9, atol=1e-9)
    # at the modes the term leads the speed by about 90 degrees and has c tau_M omega_0 A at most
    amplitude = np.abs(np.array(terms)[200:, 0]).max()
    assert 0.8 * c * TAU_M * 2 * np.pi * f0 * 0.2 < amplitude <= c * TAU_M * 2 * np.pi * f0 * 0.2 * 1.01


@pytest.mark.parametrize("base", [0.0, 6000.0])
def test_no_one_sided_term_at_zero_or_at_the_ceiling(base):
    """A slip-limited axle at 0 N m (or one at its ceiling) gets no torque from the damping."""
    state = torsional_damping_state(250.0, TAU_M, DT)
    ceiling = np.full(4, 6000.0)
    for k in range(300):
        out = np.full(4, base)
        _damp_torsion(state, 250.0, 300.0 + 5.0 * np.sin(2 * np.pi * 68.0 * k * DT) * np.ones(4), ceiling, out)
        np.testing.assert_array_equal(out, base)


def test_a_motor_without_a_speed_restarts_its_filter():
    state = torsional_damping_state(250.0, TAU_M, DT)
    out = np.full(4, 3000.0)
    _damp_torsion(state, 250.0, np.array([300.0, math.nan, 300.0, 300.0]), np.full(4, 6000.0), out)
    assert math.isnan(state[1, 2]) and out[1] == 3000.0 and state[0, BP_SCALE] == 250.0 * TAU_M / DT
    np.testing.assert_array_equal(out, 3000.0)  # a start at a constant speed adds nothing


def test_the_limit_cycle_in_very_low_adhesion_is_damped_and_the_slip_loop_settles_as_fast():
    """sec5_6 (robust) falling from dry to very low: the default damping cuts the 61/75 Hz lines of lambda_22
    to below half (docs/controller.md measures), the suppression time stays within 0.1 s."""
    from loco_analysis.damping_study import measure, run_case
    from loco_slip_control.reference import cached_reference_tables

    default = RobustSettings().torsional_damping
    assert default > 0.0
    off, on = (run_case("very_low", damping) for damping in (0.0, default))
    tables = cached_reference_tables(off.params)
    m_off, m_on = measure(off, "very_low", tables), measure(on, "very_low", tables)
    assert m_on["lambda_22"][1] < 0.5 * m_off["lambda_22"][1]
    assert m_on["suppression_s"] <= m_off["suppression_s"] + 0.1
    assert m_on["applied_torque_mean_Nm"] == pytest.approx(m_off["applied_torque_mean_Nm"], rel=0.02)


@pytest.mark.parametrize("f0, quality, dt", [(67.6, TORSIONAL_Q, 1e-3), (10.0, 0.7, 1e-3), (61.0, 5.0, 5e-4)])
def test_peak_biquad_is_scipys_iirpeak(f0, quality, dt):
    from scipy import signal

    from loco_slip_control.controller import peak_biquad

    b, a = peak_biquad(f0, quality, dt)
    b_ref, a_ref = signal.iirpeak(f0, quality, fs=1 / dt)
    np.testing.assert_allclose(b, b_ref, rtol=1e-14, atol=1e-17)
    np.testing.assert_allclose(a, a_ref, rtol=1e-14, atol=1e-17)
