"""Structure and physics of the estimation models and their derived outputs."""

import numpy as np
import pytest

from loco_core.params import load_parameters
from loco_core.suspension import suspension_elements
from loco_estimator.full import full_model, full_normal_force_rows
from loco_estimator.pitch import vertical_pitch_matrices
from loco_estimator.perturb import perturb_parameters, perturbed_fields
from loco_estimator.simplified import simplified_normal_forces


def test_simplified_normal_forces_sum_to_weight(params):
    rng = np.random.default_rng(0)
    g, m_L = params.environment.g, params.masses.locomotive
    for _ in range(5):
        beta = rng.uniform(-0.03, 0.03)
        a, fa, fc = rng.uniform(-0.5, 0.5), rng.uniform(0, 3e4, 4), rng.uniform(-5e4, 1e5)
        fn = simplified_normal_forces(params, a, fa, fc, np.sin(beta), np.cos(beta))
        np.testing.assert_allclose(fn.sum(), m_L * g * np.cos(beta), rtol=1e-12)


def test_traction_unloads_the_front_wheelset_of_each_bogie(params):
    zero = simplified_normal_forces(params, 0.0, np.zeros(4), 0.0, 0.0, 1.0)
    pulled = simplified_normal_forces(params, 0.0, np.full(4, 2e4), 8e4, 0.0, 1.0)
    assert pulled[0] < zero[0] and pulled[2] < zero[2]
    assert pulled[1] > zero[1] and pulled[3] > zero[3]


def _body_frame_forces(params, q, dq, F, u):
    """Vertical/pitch generalized forces from the force equations (3.13), (3.19) evaluated directly."""
    g_ = params.geometry
    m, g = params.masses, params.environment.g
    m_L = m.locomotive
    sinb, cosb, T = u[0], u[1], u[2:]
    el = {e.name: e for e in suspension_elements(params)}
    names = ("z_V", "z_B1", "z_B2", "theta_V", "theta_B1", "theta_B2")

    def force(name):
        e = el[name]
        return sum(e.k * c * q[names.index(k)] + e.c * c * dq[names.index(k)] for k, c in e.deflection.items())

    FS = {ij: force(f"F_S{ij}") for ij in ("11", "12", "21", "22")}
    FP = {ij: force(f"F_P{ij}") for ij in ("11", "12", "21", "22")}
    L_M = g_.L_MP + g_.L_MW
    FMB = {ij: T[k] / L_M - g_.L_MW / L_M * m.m_MH * g * cosb for k, ij in enumerate(("11", "12", "21", "22"))}
    Fa, FC = F[:4], F[4]
    a = (Fa.sum() - FC - m_L * g * sinb) / m_L  # (4.18)
    spec = a + g * sinb
    FPX = {ij: Fa[k] - m.m_W * spec for k, ij in enumerate(("11", "12", "21", "22"))}  # (3.6c), x'' = a
    FT = {i: FPX[f"{i}1"] + FPX[f"{i}2"] - m_B * spec for i, m_B in ((1, m.m_B1), (2, m.m_B2))}  # (3.6b)
    body_z = -sum(FS.values()) + m.m_V * g * cosb  # (3.13a)
    bogie_z = [
        -FP[f"{i}1"] - FP[f"{i}2"] - FMB[f"{i}1"] - FMB[f"{i}2"] + FS[f"{i}1"] + FS[f"{i}2"] + m_B * g * cosb
        for i, m_B in ((1, m.m_B1), (2, m.m_B2))
    ]  # (3.13b)
    body_pitch = (
        g_.L_V11 * FS["11"]
        + g_.L_V12 * FS["12"]
        - g_.L_V21 * FS["21"]
        - g_.L_V22 * FS["22"]
        + g_.H_VT * (FT[1] + FT[2])
        - g_.H_C * FC
    )  # (3.19a)
    bogie_pitch = [
        g_.L_P * FP[f"{i}1"]
        - g_.L_P * FP[f"{i}2"]
        - g_.L_S * FS[f"{i}1"]
        + g_.L_S * FS[f"{i}2"]
        + g_.L_MB * FMB[f"{i}1"]
        - g_.L_MB * FMB[f"{i}2"]
        + g_.H_P * (FPX[f"{i}1"] + FPX[f"{i}2"])
        + g_.H_BT * FT[i]
        for i in (1, 2)
    ]  # (3.19b)
    # (3.6a) must hold with the same a: the equilibrium substitution is consistent
    np.testing.assert_allclose(m.m_V * a, FT[1] + FT[2] - FC - m.m_V * g * sinb, rtol=1e-9, atol=1e-6)
    return np.array([body_z, *bogie_z, body_pitch, *bogie_pitch])


def test_vertical_pitch_rows_equal_force_equations(params):
    """M q'' = -K q - C q' + G_F F + G_u u equals (3.13), (3.19) with the longitudinal equilibrium."""
    _, K, C, G_F, G_u = vertical_pitch_matrices(params)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = rng.normal(0, 1e-3, 6)
        dq = rng.normal(0, 1e-2, 6)
        F = np.concatenate([rng.uniform(0, 3e4, 4), [rng.uniform(-1e5, 1e5)]])
        beta = rng.uniform(-0.03, 0.03)
        u = np.concatenate([[np.sin(beta), np.cos(beta)], rng.uniform(0, 8e3, 4)])
        matrix_form = -K @ q - C @ dq + G_F @ F + G_u @ u
        np.testing.assert_allclose(matrix_form, _body_frame_forces(params, q, dq, F, u), rtol=1e-9, atol=1e-5)


def test_grade_term_of_4_34_vanishes(params):
    _, _, _, _, G_u = vertical_pitch_matrices(params)
    scale = params.masses.locomotive * params.environment.g
    assert np.all(np.abs(G_u[3:, 0]) <= 1e-12 * scale)


def _full_static_state(model_params, reduced, beta=0.0175):
    """The full model's static state under 3 kN m per motor on a grade beta (uniform motion), and its
    normal forces (4.52)-(4.53); the forces are the plant's (nominal parameters), the model `model_params`'."""
    params = load_parameters()
    n = full_model(model_params, reduced).n_states
    _, K, _, G_F, G_u = vertical_pitch_matrices(model_params)
    u = np.array([np.sin(beta), np.cos(beta), 3e3, 3e3, 3e3, 3e3])
    x = np.zeros(n)
    x[7:11] = 3e3 * params.traction.R / params.geometry.r
    x[11] = x[7:11].sum() - params.masses.locomotive * params.environment.g * np.sin(beta)
    x[1:7] = np.linalg.solve(K, G_F @ x[7:12] + G_u @ u)
    return x, u, full_normal_force_rows(model_params, n) @ np.concatenate([x, u])


def test_full_static_normal_forces_sum_to_weight(params, reduced):
    beta = 0.0175
    x, u, fn = _full_static_state(params, reduced, beta)
    np.testing.assert_allclose(fn.sum(), params.masses.locomotive * params.environment.g * np.cos(beta), rtol=1e-9)
    # the static pitch balance agrees with the simplified statics to within the suspension's effect
    simple = simplified_normal_forces(params, 0.0, x[7:11], x[11], np.sin(beta), np.cos(beta))
    np.testing.assert_allclose(fn, simple, rtol=0.1)


def test_perturbation_is_seeded_and_spares_masses_and_radius(params):
    a = perturb_parameters(params, np.random.default_rng(7))
    b = perturb_parameters(params, np.random.default_rng(7))
    assert a == b
    assert a.masses == params.masses and a.geometry.r == params.geometry.r
    for section, name in perturbed_fields(params):
        ratio = getattr(getattr(a, section), name) / getattr(getattr(params, section), name)
        assert abs(abs(ratio - 1.0) - 0.02) < 1e-12, (section, name)
    # the gear ratio is a ratio of tooth counts, known exactly: not a model error
    assert ("traction", "R") not in perturbed_fields(params) and a.traction.R == params.traction.R
    assert all(section != "masses" for section, _ in perturbed_fields(params))


def test_positive_model_errors_raise_every_parameter_by_the_fraction(params):
    """The seed's "2 % added" (signs positive): each perturbed parameter x 1.02, the rest untouched, no draw."""
    a = perturb_parameters(params, np.random.default_rng(7), signs="positive")
    assert a == perturb_parameters(params, np.random.default_rng(8), signs="positive")
    for section, name in perturbed_fields(params):
        ratio = getattr(getattr(a, section), name) / getattr(getattr(params, section), name)
        assert abs(ratio - 1.02) < 1e-12, (section, name)
    assert a.masses == params.masses and a.geometry.r == params.geometry.r and a.traction == params.traction


def test_positive_model_errors_keep_the_static_load_split_random_ones_do_not(params, reduced):
    """Why the seed's Section 4.8 figures need the positive reading: the full model's static normal forces
    (4.52)-(4.53) depend on ratios of lengths and stiffnesses, which a common +2 % keeps and random signs do
    not. sec4_8's draw (seed 48 + MODEL_ERROR_SEED_OFFSET) moves axle 12's load by -1.2 %: the steady bias its
    full estimator showed with random signs, 0.0013 in mu against the seed's 0.001."""
    from loco_estimator.factory import MODEL_ERROR_SEED_OFFSET

    *_, nominal = _full_static_state(params, reduced)
    positive = perturb_parameters(params, np.random.default_rng(7), signs="positive")
    sec4_8_draw = perturb_parameters(params, np.random.default_rng(48 + MODEL_ERROR_SEED_OFFSET), signs="random")
    np.testing.assert_allclose(_full_static_state(positive, reduced)[2], nominal, rtol=1e-9)
    assert (_full_static_state(sec4_8_draw, reduced)[2] / nominal - 1.0)[1] < -0.01


def test_unknown_model_error_signs_are_refused(params):
    with pytest.raises(ValueError, match="signs must be one of positive, random"):
        perturb_parameters(params, np.random.default_rng(7), signs="negative")
