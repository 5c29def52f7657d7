"""Wheelset model reduction (4.5)-(4.15) against the seed's numbers."""

import numpy as np

from loco_estimator.reduction import bode_data, hankel_singular_values, hinf_norm, plot_bode, truncation_error_hinf

SEED_HSV = [11.4e-3, 11.4e-3, 6.7e-3, 6.7e-3, 95.6e-6, 95.6e-6]  # below (4.10)


def test_minimal_realisation_has_seven_states(reduced):
    assert reduced.A_min.shape == (7, 7)  # (4.5)
    assert reduced.A11.shape == (6, 6)
    assert np.all(np.linalg.eigvals(reduced.A11).real < 0)  # (4.6): stable part


def test_hankel_singular_values_match_seed(reduced):
    # the seed quotes 3 significant figures (6.7e-3 with 2): half a unit in the last quoted digit
    for got, seed, half_unit in zip(reduced.hsv, SEED_HSV, [0.05e-3, 0.05e-3, 0.05e-3, 0.05e-3, 0.05e-6, 0.05e-6]):
        assert abs(got - seed) <= half_unit, (got, seed)


def test_hsv_is_similarity_invariant(reduced):
    T = np.random.default_rng(3).standard_normal((6, 6)) + 3 * np.eye(6)
    Ti = np.linalg.inv(T)
    np.testing.assert_allclose(
        hankel_singular_values(T @ reduced.A11 @ Ti, T @ reduced.B1, reduced.C1 @ Ti), reduced.hsv, rtol=1e-6
    )


def test_truncation_error_respects_bound(reduced):
    error = truncation_error_hinf(reduced)
    bound = reduced.truncation_bound
    np.testing.assert_allclose(bound, 382.4e-6, rtol=2e-3)  # (4.12)
    assert error <= bound
    # balanced truncation error is at least the largest discarded HSV (Glover)
    assert error >= reduced.hsv[4] * (1 - 1e-3)


def test_hinf_norm_of_first_order_lag():
    # G = 1/(s + 2): ||G||_inf = 1/2 at omega = 0
    assert abs(hinf_norm(np.array([[-2.0]]), np.array([[1.0]]), np.array([[1.0]])) - 0.5) < 1e-9
    # lightly damped resonance: peak 1/(2 zeta) at omega_n
    wn, zeta = 300.0, 1e-3
    A = np.array([[0.0, 1.0], [-(wn**2), -2 * zeta * wn]])
    peak = hinf_norm(A, np.array([[0.0], [wn**2]]), np.array([[1.0, 0.0]]))
    np.testing.assert_allclose(peak, 1 / (2 * zeta * np.sqrt(1 - zeta**2)), rtol=1e-4)


def test_reduced_model_preserves_low_frequency_and_two_peaks(reduced):
    data = bode_data(reduced, np.logspace(0, 3.5, 3000))
    low = data.frequency_hz < 30.0
    np.testing.assert_allclose(data.magnitude_db_red[low], data.magnitude_db_min[low], atol=0.05)
    for f0 in (386 / (2 * np.pi), 470 / (2 * np.pi)):  # the 61 Hz and 75 Hz modes
        near = np.abs(data.frequency_hz - f0) < 2.0
        assert np.max(data.magnitude_db_red[near]) > np.max(data.magnitude_db_red[data.frequency_hz < 30]) - 40


def test_estimation_model_structure(reduced, params):
    r = params.geometry.r
    np.testing.assert_allclose(reduced.A_est[:5, 5], 0.5 * (-r * reduced.B_red[:, 0] - r * reduced.B_red[:, 1]))
    assert np.all(reduced.A_est[5] == 0.0)  # dF_a/dt = 0
    # steady rigid rotation: v_dL / omega_M of the integrator mode is r / R (3.38)
    np.testing.assert_allclose(reduced.C_red[1, 4] / reduced.C_red[0, 4], r / params.traction.R, rtol=1e-6)


def test_plot_bode_writes_png(reduced, tmp_path):
    path = plot_bode(reduced, tmp_path / "fig4_2.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_minimal_realisation_is_python_controls_minreal(params):
    # (4.5) calls SLICOT's TB01PD directly, as python-control's minreal does: the same matrices, bit for bit
    import control

    from loco_core.wheelset import output_matrix, wheelset_state_space
    from loco_estimator.reduction import MINREAL_TOL, minimal_realisation

    A_w, B_w = wheelset_state_space(params)
    reference = control.minreal(
        control.ss(A_w, B_w, output_matrix(params), np.zeros((2, 4))), tol=MINREAL_TOL, verbose=False
    )
    for ours, theirs in zip(minimal_realisation(params), (reference.A, reference.B, reference.C)):
        np.testing.assert_array_equal(ours, np.asarray(theirs))
