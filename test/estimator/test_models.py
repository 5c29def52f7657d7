"""Structure and physics of the estimation models and their derived outputs."""

import numpy as np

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


def test_full_static_normal_forces_sum_to_weight(params, reduced):
    model = full_model(params, reduced)
    n = model.n_states
    _, K, _, G_F, G_u = vertical_pitch_matrices(params)
    beta = 0.0175
    u = np.array([np.sin(beta), np.cos(beta), 3e3, 3e3, 3e3, 3e3])
    x = np.zeros(n)
    x[7:11] = 3e3 * params.traction.R / params.geometry.r
    x[11] = x[7:11].sum() - params.masses.locomotive * params.environment.g * np.sin(beta)
    x[1:7] = np.linalg.solve(K, G_F @ x[7:12] + G_u @ u)
    fn = full_normal_force_rows(params, n) @ np.concatenate([x, u])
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
