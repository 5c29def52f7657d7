"""The locomotive body's vertical/pitch statics and dynamics, as the full estimator models them (3.13)-(3.17), (3.40).

The full estimator's model (loco_estimator.full) is built on these matrices; the innovation gate of
both estimators bounds the IMU angle by `max_body_pitch`.

Vertical rows (4.4.1): (3.13) with the suspension forces (3.14), (3.15) from
loco_core.suspension, the coupler's vertical component dropped. Pitch rows
(4.4.2, cut off in the seed; derivation in docs/estimator.md): (3.19) with
the traction-rod and primary longitudinal forces replaced by the
longitudinal equilibrium of rigidly connected bodies sharing one
acceleration a = (sum F_a - F_C - F_gL sin beta) / m_L:

    F_PXij = F_aij - m_W (a + g sin beta)
    F_Ti   = F_ai1 + F_ai2 - (m_Bi + 2 m_W)(a + g sin beta)
    F_T1 + F_T2 = F_C + m_V (a + g sin beta)

giving

    I_V theta_V'' = sum(+-L_Vij F_Sij) + (H_VT - H_C) F_C + psi_V (sum F_a - F_C)
    I_Bi theta_Bi'' = L_P (F_Pi1 - F_Pi2) - L_S (F_Si1 - F_Si2) + L_MB (F_MBi1 - F_MBi2)
                      + (H_P + H_BT)(F_ai1 + F_ai2) - psi_i (sum F_a - F_C)
                      + [psi_i F_gL - H_BT F_gBi - (H_P + H_BT)(F_gWi1 + F_gWi2)] sin beta     (4.34)

with psi_V = H_VT m_V / m_L and psi_i = (H_BT m_Bi + (H_P + H_BT) 2 m_W) / m_L,
so the sin(beta) coefficient of (4.34) is identically zero (the grade acts
on every body in proportion to its mass, like the common acceleration).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from loco_core.params import LocoParameters
from loco_core.suspension import VERTICAL_PITCH, assemble, suspension_elements

VerticalPitch = tuple[
    NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]
]
"""(M, K, C, G_F, G_u) of vertical_pitch_matrices."""

N_VP = 6
"""Vertical/pitch displacements [z_V, z_B1, z_B2, theta_V, theta_B1, theta_B2] (3.16)."""


def vertical_pitch_matrices(params: LocoParameters) -> VerticalPitch:
    """M (6x6), K (6x6), C (6x6), G_F (6x5), G_u (6x6) of the vertical/pitch estimation model.

    M q'' + C q' + K q = G_F [F_a; F_C] + G_u u, q = (3.16), u = [sin, cos, T_M (4)].
    K and C come from the force elements (3.14), (3.15); G_F and G_u from the
    pitch derivation above, (3.13), (3.17) and (3.40).
    """
    m, inertia, geo = params.masses, params.inertias, params.geometry
    g = params.environment.g
    m_L = m.locomotive
    M = np.diag([m.m_V, m.m_B1, m.m_B2, inertia.I_V, inertia.I_B1, inertia.I_B2])
    # only F_P and F_S deflect z/theta; the longitudinal elements vanish on these coordinates
    K, C = assemble(suspension_elements(params), VERTICAL_PITCH)
    psi_V = geo.H_VT * m.m_V / m_L
    psi = [(geo.H_BT * m_B + (geo.H_P + geo.H_BT) * 2.0 * m.m_W) / m_L for m_B in (m.m_B1, m.m_B2)]
    G_F = np.zeros((N_VP, 5))
    G_F[3, :4] = psi_V
    G_F[3, 4] = (geo.H_VT - geo.H_C) - psi_V
    for i in range(2):
        G_F[4 + i, :4] = -psi[i]
        G_F[4 + i, 2 * i : 2 * i + 2] += geo.H_P + geo.H_BT
        G_F[4 + i, 4] = psi[i]
    L_M = geo.L_MP + geo.L_MW
    G_u = np.zeros((N_VP, 6))
    # F_MBij = T_Mij / L_M - (L_MW / L_M) F_gMH cos(beta) (3.40)
    mb_torque = 1.0 / L_M
    mb_cos = -(geo.L_MW / L_M) * m.m_MH * g
    G_u[0, 1] = m.m_V * g  # F_gV cos(beta)
    for i, m_B in enumerate((m.m_B1, m.m_B2)):
        G_u[1 + i, 1] = m_B * g - 2.0 * mb_cos  # F_gBi cos - F_MBi1 - F_MBi2
        G_u[1 + i, 2 + 2 * i : 4 + 2 * i] = -mb_torque
        sin_coefficient = psi[i] * m_L * g - geo.H_BT * m_B * g - (geo.H_P + geo.H_BT) * 2.0 * m.m_W * g
        G_u[4 + i, 0] = sin_coefficient  # (4.34): zero by construction
        G_u[4 + i, 2 + 2 * i] = geo.L_MB * mb_torque  # L_MB (F_MBi1 - F_MBi2)
        G_u[4 + i, 3 + 2 * i] = -geo.L_MB * mb_torque
    G_u[3, 0] = psi_V * m_L * g - geo.H_VT * m.m_V * g  # body row: zero by construction
    return M, K, C, G_F, G_u


def static_body_pitch(vp: VerticalPitch) -> float:
    """theta_V of the vertical/pitch model at rest on level track with zero torque: K q = G_u u0."""
    _, K, _, _, G_u = vp
    u0 = np.zeros(G_u.shape[1])
    u0[1] = 1.0  # cos(beta) = 1, sin(beta) = 0, no torque
    return float(np.linalg.solve(K, G_u @ u0)[3])


def max_body_pitch(params: LocoParameters, force: float) -> float:
    """Largest |theta_V| relative to rest on level track that traction can hold the body at, rad (statics of (4.34)).

    Every axle carrying the adhesion force +-force with the motor torques that balance it
    (T_M = F_a r / R), the coupler force 0 or n_axles times the force: K q = G_F F + G_u u.
    This is how far the IMU angle (4.19) can lie from the rail angle, noise aside.
    """
    vp = vertical_pitch_matrices(params)
    _, K, _, G_F, G_u = vp
    r_over_R = params.geometry.r / params.traction.R
    n = params.traction.n_axles
    rest = np.zeros(G_u.shape[1])
    rest[1] = 1.0
    theta_rest = static_body_pitch(vp)
    largest = 0.0
    for sign in (1.0, -1.0):
        for coupler in (0.0, n * force):
            F = np.concatenate([np.full(4, sign * force), [sign * coupler]])
            u = rest.copy()
            u[2:] = sign * force * r_over_R
            largest = max(largest, abs(float(np.linalg.solve(K, G_F @ F + G_u @ u)[3]) - theta_rest))
    return largest
