"""The assembled matrices (3.29) against Appendix A.1/A.4 and against the force equations themselves.

The force equations below are a second, independent transcription of (3.6),
(3.7), (3.13)-(3.15) and (3.19) (forces only; the external vector f is left
out): M q'' = force-form RHS must equal -(K q + C q') for any q, q'.
"""

from __future__ import annotations

import numpy as np
import pytest

from loco_core.params import load_parameters
from loco_core.suspension import COORDINATES, INDEX, locomotive_matrices
from loco_core.wheelset import torsional_frequencies_hz, wheelset_matrices


@pytest.fixture(scope="module")
def p():
    return load_parameters()


def _suspension_rhs(p, q, dq):
    """RHS of (3.6), (3.13), (3.19) from the suspension forces only (no external forces)."""
    k, c, g = p.stiffness, p.damping, p.geometry
    X = {n: q[INDEX[n]] for n in COORDINATES}
    V = {n: dq[INDEX[n]] for n in COORDINATES}
    F_T = {i: k.k_T * (X[f"x_B{i}"] - X["x_V"]) + c.c_T * (V[f"x_B{i}"] - V["x_V"]) for i in (1, 2)}  # (3.7a)
    F_PX = {ij: k.k_PX * (X[f"x_W{ij}"] - X[f"x_B{ij[0]}"]) for ij in ("11", "12", "21", "22")}  # (3.7b)
    L_V = {"11": g.L_V11, "12": g.L_V12, "21": g.L_V21, "22": g.L_V22}
    F_P, F_S = {}, {}
    for ij in ("11", "12", "21", "22"):
        i, front = ij[0], ij[1] == "1"
        s = -1.0 if front else 1.0  # (3.14): minus for front wheelsets
        F_P[ij] = k.k_P * (X[f"z_B{i}"] + s * g.L_P * X[f"theta_B{i}"]) + c.c_P * (
            V[f"z_B{i}"] + s * g.L_P * V[f"theta_B{i}"]
        )
        sv = -1.0 if i == "1" else 1.0  # (3.15): L_V minus for the front bogie
        ss = 1.0 if front else -1.0  # (3.15): L_S plus for front wheelsets
        F_S[ij] = k.k_S * (
            X["z_V"] - X[f"z_B{i}"] + sv * L_V[ij] * X["theta_V"] + ss * g.L_S * X[f"theta_B{i}"]
        ) + c.c_S * (V["z_V"] - V[f"z_B{i}"] + sv * L_V[ij] * V["theta_V"] + ss * g.L_S * V[f"theta_B{i}"])
    rhs = dict.fromkeys(COORDINATES[:13], 0.0)
    rhs["x_V"] = F_T[1] + F_T[2]  # (3.6a)
    for i in (1, 2):
        rhs[f"x_B{i}"] = F_PX[f"{i}1"] + F_PX[f"{i}2"] - F_T[i]  # (3.6b)
        for j in (1, 2):
            rhs[f"x_W{i}{j}"] = -F_PX[f"{i}{j}"]  # (3.6c)
        rhs[f"z_B{i}"] = -F_P[f"{i}1"] - F_P[f"{i}2"] + F_S[f"{i}1"] + F_S[f"{i}2"]  # (3.13b)
        rhs[f"theta_B{i}"] = (
            g.L_P * F_P[f"{i}1"]
            - g.L_P * F_P[f"{i}2"]
            - g.L_S * F_S[f"{i}1"]  # (3.19b)
            + g.L_S * F_S[f"{i}2"]
            + g.H_P * (F_PX[f"{i}1"] + F_PX[f"{i}2"])
            + g.H_BT * F_T[i]
        )
    rhs["z_V"] = -sum(F_S.values())  # (3.13a)
    rhs["theta_V"] = (
        g.L_V11 * F_S["11"]
        + g.L_V12 * F_S["12"]
        - g.L_V21 * F_S["21"]
        - g.L_V22 * F_S["22"]
        + g.H_VT * (F_T[1] + F_T[2])
    )  # (3.19a)
    return np.array([rhs[n] for n in COORDINATES[:13]])


def test_matrix_form_equals_force_form(p):
    _, C, K = locomotive_matrices(p)
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = rng.normal(scale=1e-3, size=len(COORDINATES))
        dq = rng.normal(scale=1e-2, size=len(COORDINATES))
        expected = _suspension_rhs(p, q, dq)
        got = -(K @ q + C @ dq)[:13]
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-9 * np.abs(expected).max())


def test_longitudinal_matrices_are_appendix_a1(p):
    _, C, K = locomotive_matrices(p)
    kT, kPX, cT = p.stiffness.k_T, p.stiffness.k_PX, p.damping.c_T
    K_long = np.array(
        [
            [2 * kT, -kT, 0, 0, -kT, 0, 0],
            [-kT, 2 * kPX + kT, -kPX, -kPX, 0, 0, 0],
            [0, -kPX, kPX, 0, 0, 0, 0],
            [0, -kPX, 0, kPX, 0, 0, 0],
            [-kT, 0, 0, 0, 2 * kPX + kT, -kPX, -kPX],
            [0, 0, 0, 0, -kPX, kPX, 0],
            [0, 0, 0, 0, -kPX, 0, kPX],
        ]
    )  # (A.4)
    C_long = np.zeros((7, 7))
    C_long[0, 0] = 2 * cT
    C_long[0, 1] = C_long[1, 0] = C_long[0, 4] = C_long[4, 0] = -cT
    C_long[1, 1] = C_long[4, 4] = cT  # (A.3)
    np.testing.assert_allclose(K[:7, :7], K_long)
    np.testing.assert_allclose(C[:7, :7], C_long)


def test_rotational_blocks_are_appendix_a4(p):
    M, C, K = locomotive_matrices(p)
    w = wheelset_matrices(p)
    R = p.traction.R
    assert w.M[2, 2] == pytest.approx(p.inertias.I_G + R**2 * p.inertias.I_P)  # (A.14)
    assert w.K[2, 2] == pytest.approx(p.stiffness.k_1 + p.stiffness.k_2 + R**2 * p.stiffness.k_3)  # (A.16)
    assert w.C[3, 2] == pytest.approx(-R * p.damping.c_3)  # (A.15)
    for start in (13, 17, 21, 25):
        np.testing.assert_allclose(K[start : start + 4, start : start + 4], w.K)
        np.testing.assert_allclose(C[start : start + 4, start : start + 4], w.C)
        np.testing.assert_allclose(M[start : start + 4, start : start + 4], w.M)


def test_symmetry_where_physics_says_so(p):
    """Reciprocal springs give symmetric K and C: longitudinal, vertical-pitch and rotational blocks.
    The pitch rows' longitudinal columns are not reciprocal in the seed's model ((3.7) ignores
    the pitch in the rod extensions), so the full matrix is not symmetric."""
    _, C, K = locomotive_matrices(p)
    for block in (slice(0, 7), slice(7, 13), slice(13, 29)):
        np.testing.assert_allclose(K[block, block], K[block, block].T)
        np.testing.assert_allclose(C[block, block], C[block, block].T)
    assert not np.allclose(K, K.T)


def test_torsional_modes_of_the_five_mass_wheelset(p):
    """Reading notes: about 61 Hz, 75 Hz and 561 Hz."""
    np.testing.assert_allclose(torsional_frequencies_hz(p), [61, 75, 561], rtol=0.01)
